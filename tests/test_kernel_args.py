"""Kernel arguments by name (tbuffer/pipeline/kernel_args.py): the order comes from the
kernel's signature in cl/, and a name the two sides do not share fails loudly."""
import pytest

from tbuffer.pipeline.kernel_args import (KernelArgumentError, kernel_parameters,
                                          ordered_args, parameters_of)

SOURCE = """
/* a comment, (with, commas) */
__kernel void other(__global float* a) {}
__kernel void demo(__global const ulong* tbuffer, /* inline, comment */
                   __constant const View* view,   // trailing, comment
                   int n, __global float* out)
{
}
"""


def test_parameters_in_the_signature_order_without_comments():
    assert parameters_of(SOURCE, "demo") == ("tbuffer", "view", "n", "out")
    assert parameters_of(SOURCE, "other") == ("a",)


def test_named_arguments_come_back_in_the_kernel_order():
    import tbuffer.pipeline.kernel_args as ka
    ka.kernel_parameters.cache_clear()
    params = kernel_parameters("resolve.cl", "resolve_shade")
    assert len(params) == 31 and params[0] == "tbuffer" and params[-1] == "preview_out"
    values = {p: i for i, p in enumerate(params)}
    assert ordered_args("resolve.cl", "resolve_shade", **dict(reversed(values.items()))) == \
        list(range(31))


@pytest.mark.parametrize("change", ["missing", "unknown", "renamed"])
def test_a_name_the_kernel_does_not_have_fails_and_names_it(change):
    named = {p: p for p in kernel_parameters("shadow_window.cl", "shadow_occupancy")}
    if change == "missing":
        del named["faces"]
    elif change == "unknown":
        named["extra"] = 1
    else:
        named["face"] = named.pop("faces")
    with pytest.raises(KernelArgumentError, match="faces" if change != "unknown" else "extra"):
        ordered_args("shadow_window.cl", "shadow_occupancy", **named)


def test_the_stages_name_every_parameter_of_their_kernels():
    """The host calls' names, read from their source, are the kernels' parameters: a
    parameter renamed or added in cl/ fails here without a render."""
    import ast
    import inspect
    from tbuffer.pipeline import resolve, shadows
    calls = 0
    for module in (resolve, shadows):
        for node in ast.walk(ast.parse(inspect.getsource(module))):
            if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "ordered_args":
                file, kernel = (a.value for a in node.args[:2])
                names = {k.arg for k in node.keywords if k.arg}
                if any(k.arg is None for k in node.keywords):      # resolve's output planes
                    names |= {arg for _, arg, _, _ in resolve.ResolveStage.OUTPUTS
                              + resolve.ResolveStage.RUN_OUTPUTS
                              + resolve.ResolveStage.ASKED_OUTPUTS}
                assert names == set(kernel_parameters(file, kernel)), kernel
                calls += 1
    assert calls == 3
