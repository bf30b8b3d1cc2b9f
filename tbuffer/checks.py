"""Checks that a scene can be rendered as asked, shared by both renderers."""
from __future__ import annotations

import numpy as np

from .errors import DeviceError, SceneError
from .relativity import object_from_camera
from .shapes import box_size


def _inside(shape: str, params: dict, x: np.ndarray) -> bool:
    """Is the point x (object rest frame) strictly inside a closed sphere or box?"""
    transform = params.get("transform")
    if transform is not None:
        x = np.linalg.solve(transform[:3, :3], x - transform[:3, 3])
    center = np.asarray(params.get("center", (0.0, 0.0, 0.0)))
    if shape == "sphere":
        return bool(np.linalg.norm(x - center) < params.get("radius", 1.0))
    if shape == "box":
        half = box_size(params.get("size", (1.0, 1.0, 1.0))) / 2
        return bool(np.all(np.abs(x - center) < half))
    return False


HOST_BYTES_PER_PIXEL = 64      # output channels, keys and working copies, both renderers


def check_renderable(scene, geometry) -> None:
    """Raise SceneError when the camera sits inside a closed object at the imaging time, or
    DeviceError when the image cannot fit in the host's free memory."""
    import psutil
    cam = scene.camera
    need = cam.width * cam.height * HOST_BYTES_PER_PIXEL
    free = psutil.virtual_memory().available
    if need > free:
        raise DeviceError(f"{scene.source}: a {cam.width}x{cam.height} image needs about "
                          f"{need / 2**30:.1f} GiB of host memory, {free / 2**30:.1f} GiB are free")
    for i, obj in enumerate(scene.objects):
        fr = scene.frames[scene.frame_index(obj.frame)]
        x_object, _ = object_from_camera(cam.position, cam.time, fr.beta, scene.c, fr.origin,
                                         fr.origin_time)
        if _inside(obj.shape, obj.params, x_object):
            raise SceneError(f"{scene.source}: the camera at {cam.position.tolist()} is inside "
                             f"object {i} ({obj.name}, a {obj.shape}) at the imaging time "
                             f"{cam.time}: nothing outside it would be visible")
