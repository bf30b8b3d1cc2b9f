"""The OpenGL back end's GLSL sources (tbuffer/opengl/glsl/, shipped as package data).

Each program is assembled from: a version header, the host's defines, cl/tb_formulas.h (the
one definition of the ray formulas, shared with the OpenCL kernels: its macros are written
over functions that GLSL has too), glsl/tb_common.glsl and the stage's file. The shaders
keep to GLSL ES 3.00 (WebGL2), so the only difference between desktop GL and the browser
is the header.
"""
from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path

# Mesa and every desktop driver of GL 4.3+ (ARB_ES3_compatibility) take ES 3.00 shaders
# as they are; WebGL2 takes the same text.
VERSION_HEADER = "#version 300 es\n"
# Desktop GLSL for the one stage that uses double where the driver has it (resolve.frag's
# hit distance under TB_FP64); the same text otherwise.
DESKTOP_HEADER = "#version 430 core\n"


def glsl_dir() -> Path:
    return Path(str(resources.files("tbuffer.opengl").joinpath("glsl")))


@lru_cache(maxsize=None)
def glsl_file(name: str) -> str:
    return (glsl_dir() / name).read_text()


@lru_cache(maxsize=None)
def shared_formulas() -> str:
    """cl/tb_formulas.h with its line continuations joined (GLSL ES 3.00 has them, some
    drivers do not) and its include guard kept."""
    from ..pipeline.opencl import kernel_dir
    return (kernel_dir() / "tb_formulas.h").read_text().replace("\\\n", " ")


# The setup pass's transform-feedback outputs (glsl/setup.vert), interleaved in this order:
# a row of 29 floats per triangle, which the quad path reads per instance
SETUP_VARYINGS = ("t_edge0", "t_edge1", "t_edge2", "t_den", "t_box", "t_num", "t_corners",
                  "t_corner2")

# Files a stage's source starts with after tb_common.glsl (GLSL has no #include)
STAGE_INCLUDES = {"resolve.frag": ("tb_spectral.glsl",), "setup.vert": ("tb_setup.glsl",),
                  "visibility_points.vert": ("tb_setup.glsl",),
                  "visibility.vert": ("tb_tiles.glsl",),
                  # the desktop's compacted point path (compute shaders: not in WebGL2)
                  "setup.comp": ("tb_setup.glsl", "tb_compact.glsl"),
                  "wide_tiles.comp": ("tb_tiles.glsl", "tb_compact.glsl"),
                  "visibility_compact.vert": ("tb_compact.glsl",),
                  "visibility_tiles.vert": ("tb_tiles.glsl", "tb_compact.glsl")}


def program_source(stage: str, defines: dict | None = None,
                   header: str = VERSION_HEADER) -> str:
    """Source of glsl/<stage> ready to compile: header, `#define NAME value` per define,
    the shared formulas, tb_common.glsl, the stage's includes, the stage."""
    lines = [header]
    lines += [f"#define {k} {v}\n" for k, v in (defines or {}).items()]
    parts = ["tb_common.glsl", *STAGE_INCLUDES.get(stage, ()), stage]
    return "".join(lines) + shared_formulas() + "\n" + "\n".join(glsl_file(f) for f in parts)


PAGE_TILE = 16                  # the page's resolve tiles (tiles.frag), pixels a side


def webgl_programs(tex_width: int = 2048, textures: int = 1, lights: int = 1,
                   features: dict | None = None) -> dict:
    """name -> (vertex source, fragment source, transform-feedback varyings) of every
    program of the back end as a WebGL2 page would build it (GLSL ES 3.00, the float hit
    distance): what tests/test_opengl.py compiles and links in headless Chromium.
    features: resolve.frag's scene defines (TB_LAMBERT, TB_SHADING, TB_TEXTURED,
    TB_ONE_FRAME, as GLRenderer sets them: renderer.resolve_features), or None: each decided
    per pixel."""
    base = {"TB_TEX_WIDTH": tex_width}
    resolve = dict(base, TB_TEXTURES=textures, TB_LIGHTS=lights, TB_FP64=0, **(features or {}))
    programs = {
        "points": ("visibility_points.vert", "visibility.frag", base, ()),
        # the page's point path, its setup done in the page's script (tbufferSetupRows)
        "rows": ("visibility_rows.vert", "visibility.frag", base, ()),
        "setup": ("setup.vert", "empty.frag", base, SETUP_VARYINGS),
        "quads": ("visibility.vert", "visibility.frag", base, ()),
        "background": ("fullscreen.vert", "background.frag", base, ()),
        "resolve": ("fullscreen.vert", "resolve.frag", dict(resolve, TB_DOPPLER=0), ()),
        "resolve_doppler": ("fullscreen.vert", "resolve.frag", dict(resolve, TB_DOPPLER=1), ()),
        "display": ("fullscreen.vert", "display.frag", base, ()),      # the viewer's preview
        "display_tiles": ("display_tiles.vert", "display.frag", dict(base, TB_TILE=PAGE_TILE), ()),
        # the page's resolve over covered tiles (a CPU WebGL2 shades every fragment)
        "tiles": ("fullscreen.vert", "tiles.frag", dict(base, TB_TILE=PAGE_TILE), ()),
        "resolve_tiles": ("resolve_tiles.vert", "resolve.frag",
                          dict(resolve, TB_DOPPLER=0, TB_TILE=PAGE_TILE), ()),
        "resolve_doppler_tiles": ("resolve_tiles.vert", "resolve.frag",
                                  dict(resolve, TB_DOPPLER=1, TB_TILE=PAGE_TILE), ()),
    }
    return {name: (program_source(v, d), program_source(f, d), list(varyings))
            for name, (v, f, d, varyings) in programs.items()}
