"""T-Buffer: fast visualisation of relativistic effects in spacetime.

    scene = tbuffer.load_scene("teapot", width=512, height=512, beta=(0.9, 0, 0))
    img = tbuffer.Renderer().render(scene)        # or tbuffer.GLRenderer(): OpenGL
    img.save("teapot.exr")

    renderer, prepared = tbuffer.Renderer(), tbuffer.prepare(scene)   # tbuffer/prepared.py
    frames = [renderer.render(prepared, t) for t in (0.0, 0.5, 1.0)]  # nothing rebuilt
"""
from .errors import DeviceError, SceneError, TBufferError
from .image import Image, read_exr
from .scene import Scene, builtin_names, load_scene

__version__ = "0.1.0"


# Submodules that `tbuffer.NAME` imports on first use, so that `import tbuffer` stays fast
# (diff: matplotlib, FLIP; notebook: the viewer's aiohttp) and `tbuffer.diff.compare(a, b)`
# works without `import tbuffer.diff`.
LAZY_SUBMODULES = ("diff", "notebook")


def __getattr__(name):
    # The OpenCL renderer imports pyopencl; load it only when asked for.
    if name == "Renderer":
        from .pipeline.renderer import Renderer
        return Renderer
    if name == "GLRenderer":            # the OpenGL back end (moderngl, EGL): on first use
        from .opengl import GLRenderer
        return GLRenderer
    if name == "prepare":            # geometry, shapes, trimesh: loaded when first asked for
        from .prepared import prepare
        return prepare
    if name in LAZY_SUBMODULES:
        import importlib
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'tbuffer' has no attribute {name!r}")


__all__ = ["load_scene", "prepare", "Renderer", "GLRenderer", "Image", "read_exr", "Scene",
           "builtin_names", "TBufferError", "SceneError", "DeviceError"]
