"""One source for the constants the host shares with the kernels: cl/tb_types.h. The host
reads them (tbuffer/pipeline/constants.py); no Python source assigns one a number or
passes it as a -D option, and no other kernel source defines one again."""
import ast
import re
from pathlib import Path

from tbuffer.pipeline import constants
from tbuffer.pipeline.opencl import kernel_dir

ROOT = Path(__file__).resolve().parents[1]
PYTHON_DIRS = ("tbuffer", "raytrace_ref", "bench", "tests")


def header_names() -> set[str]:
    return set(constants.header_constants())


def python_copies(source: str, names: set[str]) -> list[str]:
    """Where `source` gives one of `names` a number by hand: `NAME = 16`, `A, B = 1, 2`,
    or a keyword NAME=16 (a -D option to a kernel build)."""
    found = []
    if not re.search(r"\b(%s)\b" % "|".join(map(re.escape, names)), source):
        return found                    # (no name in it: nothing to parse)

    def is_number(node) -> bool:
        return (isinstance(node, ast.Constant) and isinstance(node.value, (int, float))
                or isinstance(node, ast.UnaryOp) and is_number(node.operand))
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                pairs = ([(target, node.value)] if isinstance(target, ast.Name) else
                         zip(target.elts, node.value.elts)
                         if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple)
                         else [])
                found += [f"line {node.lineno}: {t.id} = ..." for t, v in pairs
                          if isinstance(t, ast.Name) and t.id in names and is_number(v)]
        if isinstance(node, ast.Call):
            found += [f"line {node.lineno}: {k.arg}=..." for k in node.keywords
                      if k.arg in names and is_number(k.value)]
    return found


def test_the_header_constants_are_read():
    defined = constants.header_constants()
    # every whole-number #define of the header, and nothing else (the guard, floats, macros)
    assert {"TB_TRANSLUCENT", "TB_CULL_BACK", "LANES", "CLUSTER", "TILE_W", "CHUNK",
            "TB_RESOLVE_RUN", "TB_CLUSTER_BINNED"} <= set(defined)
    assert "TB_TYPES_H" not in defined
    assert constants.TB_CLUSTER_BINNED == 0x10000 and constants.CLUSTER % constants.LANES == 0
    assert constants.parse_defines("#define A 0x10 /* x */\n#define B 2.5f\n#define C(x) 1\n"
                                   "  #  define D 7\n#define E 3 // y\n") == {"A": 16, "D": 7,
                                                                             "E": 3}


def test_no_python_source_defines_a_header_constant_by_hand():
    names = header_names()
    copies = {}
    for folder in PYTHON_DIRS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            found = python_copies(path.read_text(), names)
            if found:
                copies[str(path.relative_to(ROOT))] = found
    assert copies == {}


def test_the_python_scan_finds_a_copy():
    names = {"LANES", "TB_CULL_BACK", "CHUNK"}
    source = ("LANES = 16\nTB_TRANSLUCENT, TB_CULL_BACK = 1, 2\n"
              "k = programs.kernel('raster.cl', 'raster', CHUNK=64)\nOTHER = LANES\n")
    assert len(python_copies(source, names)) == 3


def test_no_other_kernel_source_defines_a_header_constant():
    names = header_names()
    again = {}
    for path in sorted(kernel_dir().glob("*")):
        if path.suffix in (".cl", ".h") and path.name != constants.HEADER:
            defined = re.findall(r"^[ \t]*#[ \t]*define[ \t]+(\w+)", path.read_text(), re.M)
            if names & set(defined):
                again[path.name] = sorted(names & set(defined))
    assert again == {}


def test_a_triangles_columns_fit_the_largest_image():
    """TriRows.columns holds a box's first and last pixel column in TB_COLUMN_BITS each,
    below the TB_ROWS_TRANSLUCENT bit (raster.cl reads which halves of a tile row a
    triangle meets from them): every column of the largest image a scene may ask for fits,
    and the two fields do not reach the flag."""
    from tbuffer.scene import MAX_IMAGE_SIZE
    defined = constants.header_constants()
    bits = defined["TB_COLUMN_BITS"]
    assert MAX_IMAGE_SIZE - 1 < 1 << bits
    assert (1 << (2 * bits)) <= defined["TB_ROWS_TRANSLUCENT"]
