"""The OpenGL back end of the T-Buffer (the paper's section 4.2 on a GPU rasterizer):
headless through EGL with moderngl (Mesa's llvmpipe on a CPU-only machine, the vendor's
driver on a GPU). docs/opengl.md describes it."""
from .renderer import GLRenderer, check_supported

__all__ = ["GLRenderer", "check_supported"]
