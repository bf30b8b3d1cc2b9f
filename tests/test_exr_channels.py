"""The EXR channels as written (docs/conventions.md, "Outputs: EXR channels"), read straight
from the file with the OpenEXR module, not through tbuffer's own reader (a sign or unit
slip made on write and undone on read would pass a round trip), against closed forms:
T = t_camera - s / c, Z = s, ID the triangle over the whole scene, OBJ the object; -inf,
+inf and 2^32 - 1 where nothing is visible."""
import numpy as np

from tbuffer.tools import reference

from conftest import scene_from_toml

C = 2.0                                    # not 1: T must divide the distance by c
T_CAMERA = 1.0
BETA = np.array([0.6, 0.0, 0.0])
# (frame velocity, rest-frame vertices of its triangles): a wall at rest in S (two
# triangles, IDs 0 and 1; sky above and below it) and one triangle moving across in front
# (ID 2), whose image the backward ray in its frame gives (tbuffer/tools/reference.py)
OBJECTS = [
    (np.zeros(3), [[(-6.0, -4.0, -10.0), (6.0, -4.0, -10.0), (6.0, 4.0, -10.0)],
                   [(-6.0, -4.0, -10.0), (6.0, 4.0, -10.0), (-6.0, 4.0, -10.0)]]),
    (BETA, [[(-3.0, -2.0, -5.0), (3.0, -2.0, -5.0), (0.0, 2.5, -5.0)]]),
]
SCENE = f"""
c = {C}
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 60.0
width = 48
height = 36
time = {T_CAMERA}
[render]
shading = "flat"
[[frames]]
name = "ship"
beta = [{BETA[0]}, {BETA[1]}, {BETA[2]}]
"""


def expected_channels(camera):
    """Per pixel centre, the nearest hit over every triangle in its own rest frame: (s, ID,
    OBJ) with s = inf, 2^32 - 1 where none, and whether the pixel is clear of every edge
    (barycentric coordinates beyond 0.02 of the edges), where the ID must be exact."""
    d = reference.camera_rays(camera)
    best_s = np.full(d.shape[:2], np.inf)
    ids = np.full(d.shape[:2], 2**32 - 1, np.uint32)
    objs = ids.copy()
    clear = np.ones(d.shape[:2], bool)
    prim = 0
    for obj, (beta, triangles) in enumerate(OBJECTS):
        x_from, _, dp = reference.backward_ray(camera.position, camera.time, d, beta, C)
        for tri in triangles:
            v0, v1, v2 = np.asarray(tri)
            n = np.cross(v1 - v0, v2 - v0)
            s = (n @ (v0 - x_from)) / (dp @ n)
            hit = x_from + s[..., None] * dp
            # barycentric coordinates of the hit on the triangle's plane
            area = n @ n
            bary = np.stack([np.cross(b - hit, c - hit) @ n / area
                             for b, c in ((v1, v2), (v2, v0), (v0, v1))])
            inside = (bary >= 0).all(0) & (s > 0)
            clear &= (np.abs(bary) > 0.02).all(0) | ~(s > 0)
            nearer = inside & (s < best_s)
            best_s[nearer], ids[nearer], objs[nearer] = s[nearer], prim, obj
            prim += 1
    return best_s, ids, objs, clear


def mesh_objects(tmp_path) -> str:
    text = SCENE
    for i, (beta, triangles) in enumerate(OBJECTS):
        path = tmp_path / f"object{i}.obj"
        path.write_text("".join(f"v {x} {y} {z}\n" for tri in triangles for x, y, z in tri) +
                        "".join(f"f {3 * k + 1} {3 * k + 2} {3 * k + 3}\n"
                                for k in range(len(triangles))))
        frame = "ship" if beta.any() else "camera"
        text += f'\n[[objects]]\nshape = "mesh"\nframe = "{frame}"\npath = "{path}"\n'
    return text


def test_exr_channels_hold_the_closed_form_time_distance_and_ids(renderer, tmp_path):
    import OpenEXR
    scene = scene_from_toml(mesh_objects(tmp_path), tmp_path)
    out = tmp_path / "out.exr"
    renderer.render(scene).save(out)
    with OpenEXR.File(str(out), separate_channels=True) as f:
        ch = {name: np.array(c.pixels) for name, c in f.channels().items()}
    assert {"T", "Z", "ID", "OBJ"} <= set(ch)
    assert ch["T"].dtype == ch["Z"].dtype == np.float32
    assert ch["ID"].dtype == ch["OBJ"].dtype == np.uint32

    s, ids, objs, clear = expected_channels(scene.camera)
    hit = np.isfinite(s)
    for what, part in (("wall", objs == 0), ("moving triangle", objs == 1),
                       ("nothing", ~hit)):
        assert (part & clear).mean() > 0.1, what     # every kind of pixel is tested
    np.testing.assert_array_equal(ch["ID"][clear], ids[clear])
    np.testing.assert_array_equal(ch["OBJ"][clear], objs[clear])
    seen = clear & hit
    np.testing.assert_allclose(ch["Z"][seen], s[seen], rtol=1e-5)
    np.testing.assert_allclose(ch["T"][seen], T_CAMERA - s[seen] / C, rtol=1e-5, atol=1e-5)
    empty = clear & ~hit
    assert (ch["T"][empty] == -np.inf).all() and (ch["Z"][empty] == np.inf).all()
