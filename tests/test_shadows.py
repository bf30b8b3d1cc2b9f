"""Shadow T-Buffers: exact for a light at rest with the occluders, bounded otherwise."""
import numpy as np
import pytest

from tbuffer.tools import reference

from conftest import scene_from_toml

SCENE = """
[camera]
position = [0.0, 3.0, 4.0]
look_at = [0.0, 0.0, -6.0]
fov = 60.0
width = 128
height = 128
time = 10.0
[render]
shading = "lambert"
ambient = 0.1
shadows = {shadows}
[[frames]]
name = "ship"
beta = {beta}
[[objects]]
shape = "plane"
frame = "ship"
center = [0.0, -1.0, -6.0]
size = [20.0, 20.0]
divisions = 10
[[objects]]
shape = "sphere"
frame = "ship"
center = [0.0, 0.5, -6.0]
radius = 1.0
subdivisions = 4
[[lights]]
frame = "{light_frame}"
position = [1.5, 6.0, -4.0]
intensity = [40.0, 40.0, 40.0]
"""


def floor_points_in_ship_frame(img, scene):
    cam, beta = scene.camera, scene.frames[1].beta
    x_from, _, dp = reference.backward_ray(cam.position, cam.time, reference.camera_rays(cam),
                                           beta)
    return x_from + np.where(np.isfinite(img.z), img.z, 0)[..., None] * dp


def segment_sphere_distance(p, light, center):
    """Distance from `center` to the segment p -> light, for points p (..., 3)."""
    seg = light - p
    t = np.clip(((center - p) * seg).sum(-1) / (seg * seg).sum(-1), 0, 1)
    return np.linalg.norm(p + t[..., None] * seg - center, axis=-1)


@pytest.mark.parametrize("beta", ["[0.0, 0.0, 0.0]", "[0.8, 0.0, 0.0]", "[0.3, 0.0, -0.6]"])
def test_shadow_of_light_at_rest_with_occluder_is_the_static_shadow(renderer, tmp_path,
                                                                    save_on_failure, beta):
    scene = scene_from_toml(SCENE.format(shadows="true", beta=beta, light_frame="ship"), tmp_path)
    img = renderer.render(scene)
    save_on_failure(("shadow", img))
    assert img.info["shadow_error_bound"] == 0.0
    floor = img.obj_id == 0
    p = floor_points_in_ship_frame(img, scene)
    dist = segment_sphere_distance(p, np.array([1.5, 6.0, -4.0]), np.array([0.0, 0.5, -6.0]))
    shadowed = img.rgb[..., 0] < 0.8 * 0.1 + 1e-4
    # Away from the penumbra band (tessellation + a texel or two), the mask is exact.
    sure_in, sure_out = floor & (dist < 0.95), floor & (dist > 1.05)
    assert sure_in.sum() > 50 and sure_out.sum() > 1000
    assert shadowed[sure_in].all()
    assert not shadowed[sure_out].any()


def test_nothing_to_cast_a_shadow_gives_the_unshadowed_image(renderer, tmp_path):
    """A lone convex sphere can only shadow its own dark side: with shadows on, every lit
    pixel keeps exactly the value it has with shadows off (no acne)."""
    def render(shadows):
        scene = scene_from_toml(SCENE.format(shadows=shadows, beta="[0.8, 0.0, 0.0]",
                                             light_frame="ship"), tmp_path)
        scene.objects = scene.objects[1:]
        return renderer.render(scene)
    on, off = render("true"), render("false")
    assert on.covered.sum() > 300
    np.testing.assert_array_equal(on.prim_id, off.prim_id)
    same = on.rgb == off.rgb
    assert same.all(axis=-1).mean() > 0.998


def test_lamp_in_another_frame_shadow_moves_with_retardation(renderer, tmp_path, save_on_failure):
    """A lamp at rest in S lights a floor and sphere flying at 0.8c: the shadow test is the
    retarded photon's segment against the sphere in its own frame. The exact lists test that
    very segment, so the mask is exact up to the sphere's tessellation (bound 0)."""
    scene = scene_from_toml(SCENE.format(shadows="true", beta="[0.8, 0.0, 0.0]",
                                         light_frame="camera"), tmp_path)
    img = renderer.render(scene)
    save_on_failure(("lamp", img))
    bound = img.info["shadow_error_bound"]
    assert bound == 0.0
    cam = scene.camera
    floor = img.obj_id == 0
    beta = scene.frames[1].beta
    # Receiver events in S, the retarded photon from the lamp (at rest in S), into the ship frame.
    d = reference.camera_rays(cam)
    z = np.where(np.isfinite(img.z), img.z, 0)
    x_p, t_p = cam.position + z[..., None] * d, cam.time - z
    lamp = np.array([1.5, 6.0, -4.0])
    r = np.linalg.norm(x_p - lamp, axis=-1)
    x_e_ship, _ = reference.boost(np.broadcast_to(lamp, x_p.shape), t_p - r, beta)
    x_p_ship, _ = reference.boost(x_p, t_p, beta)
    dist = segment_sphere_distance(x_p_ship, x_e_ship, np.array([0.0, 0.5, -6.0]))
    shadowed = img.rgb[..., 0] < 0.8 * 0.1 + 1e-4
    margin = 0.05 + bound
    sure_in, sure_out = floor & (dist < 1 - margin), floor & (dist > 1 + margin)
    assert sure_in.sum() > 30
    assert shadowed[sure_in].all()
    assert not shadowed[sure_out].any()


@pytest.mark.parametrize("box_frame,box_beta", [("camera", 0.0), ("ship", 0.1)])
def test_light_inside_a_closed_box_lights_nothing_outside(renderer, tracer, tmp_path,
                                                          box_frame, box_beta):
    """A lamp inside a closed opaque box: every face the lamp sees is a back face and an
    exit. At rest with the lamp (static map) the floor outside is dark; moving past it
    (exact lists) the box holds the lamp only for the later emission times, and the floor
    agrees with the ray tracer."""
    scene = scene_from_toml(f"""
[camera]
position = [0.0, 6.0, 8.0]
look_at = [0.0, 0.0, -2.0]
width = 64
height = 48
time = 0.0
[render]
shadows = true
ambient = 0.1
[[frames]]
name = "ship"
beta = [{box_beta}, 0.0, 0.0]
[[objects]]
shape = "plane"
center = [0.0, 0.0, -2.0]
size = [30.0, 30.0]
[[objects]]
shape = "box"
frame = "{box_frame}"
center = [0.0, 3.0, -2.0]
size = 6.0
[[lights]]
position = [0.0, 3.0, -2.0]
intensity = [200.0, 200.0, 200.0]
""", tmp_path)
    img = renderer.render(scene)
    floor = img.obj_id == 0
    assert floor.sum() > 500
    if box_beta == 0.0:
        np.testing.assert_allclose(img.rgb[floor], 0.08, atol=1e-4)   # ambient 0.1 x 0.8
    ref = tracer.render(scene)
    both = floor & (ref.obj_id == 0)
    off = np.abs(img.rgb - ref.rgb).max(axis=2) > 0.05 * np.abs(ref.rgb).max(axis=2)
    assert off[both].mean() <= 0.005
    assert (ref.rgb[both][:, 0] > 0.0801).any() == (box_beta > 0)  # lit only when moving
