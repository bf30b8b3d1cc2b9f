"""The bench's scenes: the paper's table scenes, the feature variants of the teapot and the
sphere grids of the triangle sweeps."""
from __future__ import annotations

import math




# ----------------------------------------------------------------------------- scenes

def table_scene(name: str, beta: float, size: int, shadows: bool):
    from ...scene import load_scene
    scene = load_scene(name, width=size, height=size, beta=(beta, 0.0, 0.0))
    scene.render.shadows = bool(shadows)
    return scene


def _lamp_in_camera_frame(scene):
    scene.render.shadows = True
    for light in scene.lights:
        light.frame = "camera"


def _issue13_box(scene):
    """Issue 13's scene instead of the teapot: a 2-unit box passing at 0.8c over a floor
    and a cylinder at rest, the lamp at rest with the floor (exact moving-occluder
    shadows), at the teapot's pixel count."""
    from ...scene import load_scene
    pixels = scene.camera.width * scene.camera.height
    w = max(int(round((pixels * 1.5) ** 0.5)), 3)
    return load_scene("shadow_box", width=w, height=max(int(round(w / 1.5)), 2))


def _blur(scene):
    scene.camera.shutter, scene.camera.samples = 0.05, 8


def _translucent(scene):
    for o in scene.objects:
        o.material.opacity = 0.5


def _doppler(scene):
    scene.render.doppler = scene.render.searchlight = True


def _spp(n: int):
    def set_spp(scene):
        scene.render.spp = n
    return set_spp


# Features measured against the plain teapot 0.9c frame: (label, change to the scene, or a
# function returning the scene to use instead).
FEATURES = [
    ("plain", lambda scene: None),
    ("shadows, light at rest with the teapot", lambda scene: setattr(scene.render, "shadows", True)),
    ("shadows, lamp in the camera frame (exact lists)", _lamp_in_camera_frame),
    ("shadows, issue 13 box at 0.8c, lamp with the floor", _issue13_box),
    ("motion blur, 8 imaging times", _blur),
    ("translucency, opacity 0.5", _translucent),
    ("Doppler + searchlight", _doppler),
    ("anti-aliasing, spp 4", _spp(4)),
    ("anti-aliasing, spp 16", _spp(16)),
]


def _grid_scene(objects: list, fov: float, width: int, height: int, beta: float,
                distance: float, source: str, name: str):
    """The bench's sphere grids: `objects` at rest in frame "grid" passing at beta, the
    camera at the origin looking down -z at `distance`, lit like the teapot; named
    NAME_TRIANGLES."""
    from ...scene import parse_scene
    data = {"c": 1.0,
            "camera": {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -distance],
                       "up": [0.0, 1.0, 0.0], "fov": fov, "width": int(width),
                       "height": int(height), "time": 12.0},
            "render": {"shading": "lambert", "ambient": 0.1},
            "frames": [{"name": "grid", "beta": [float(beta), 0.0, 0.0]}],
            "objects": objects,
            "lights": [{"frame": "grid", "position": [4.0, 12.0, 0.0],
                        "intensity": [200.0, 200.0, 200.0]}]}
    tri = sum(20 * 4 ** o["subdivisions"] for o in objects)
    return parse_scene(data, source=source, name=f"{name}_{tri}")


def sphere_grid_scene(subdivisions: int, width: int = 512, height: int = 512, beta: float = 0.9,
                      n: int = 4, count: int | None = None):
    """The first `count` (default n*n) spheres of an n x n grid of icospheres, 20 x 4^s
    triangles each (n = 4: 1,280 at s=1 .. 1,310,720 at s=6; 13 spheres at s=6: 1,064,960),
    at rest in a frame passing at beta, lit like the teapot. Screen coverage does not change
    with s, so the cost grows with the triangle count alone."""
    spacing = 1.5
    objects = [{"shape": "sphere", "frame": "grid", "radius": 0.6, "subdivisions": int(subdivisions),
                "center": [(i - (n - 1) / 2) * spacing, (j - (n - 1) / 2) * spacing, -12.0],
                "color": [0.8, 0.7, 0.6]}
               for j in range(n) for i in range(n)][:count or n * n]
    return _grid_scene(objects, 50.0, width, height, beta, 12.0,
                       f"bench sphere grid s={subdivisions}", "sphere_grid")


def scene_beta(scene) -> float:
    """Speed (|beta|) of the first declared frame, 0 for a scene at rest."""
    if len(scene.frames) < 2:
        return 0.0
    return float(math.sqrt(sum(float(b) ** 2 for b in scene.frames[1].beta)))


# The dense anchor case (issue 27): 20 x 6 icospheres of subdivision 5 (20,480 triangles
# each: 2,457,600 in all), touching in rows that fill the view's height, passing at beta.
# 20 columns: at 0.9c aberration squeezes the grid's apparent width to about half, and 20
# columns still fill 16:9 (about 77% of the pixels covered at 0.9c and at rest alike).
DENSE_GRID = (20, 6)
DENSE_SUBDIVISIONS = 5


def dense_scene(width: int = 1920, height: int = 1080, beta: float = 0.9,
                subdivisions: int = DENSE_SUBDIVISIONS, grid: tuple = DENSE_GRID):
    """grid[0] x grid[1] touching icospheres (radius 0.5, spacing 1) at distance 10 in a
    frame passing at beta, the camera's field of view fitted to the grid's height: the
    spheres cover about 77% of the image at 0.9c and at rest, and the triangles are small
    (a few pixels each at 1080p)."""
    cols, rows = (int(v) for v in grid)
    distance = 10.0
    fov = 2.0 * math.degrees(math.atan(rows / 2.0 / distance))
    objects = [{"shape": "sphere", "frame": "grid", "radius": 0.5,
                "subdivisions": int(subdivisions),
                "center": [i - (cols - 1) / 2.0, j - (rows - 1) / 2.0, -distance],
                "color": [0.8, 0.7, 0.6]}
               for j in range(rows) for i in range(cols)]
    return _grid_scene(objects, fov, width, height, beta, distance,
                       f"bench dense grid {cols}x{rows} s={subdivisions}", "dense")
