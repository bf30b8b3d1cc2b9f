"""Spectral Doppler colour shift and searchlight effect (tbuffer/spectral.py, cl/tb_spectral.h).

Closed forms first: a grey surface lit by a blackbody light at rest with it, seen with
Doppler factor D, is a blackbody at D*T (exactly, per unit wavelength D^5 P_T(D lambda) =
P_{DT}(lambda)); lights in other frames shift by D_L too. Then spectral.py against
colour-science and the tables against direct integration.
"""
import math

import numpy as np
import pytest

import tbuffer
from tbuffer import spectral as sp
from tbuffer.image import exposure_stops, read_exr
from tbuffer.lights import blackbody_rgb, light_rgb
from tbuffer.tools import reference

from conftest import run_main, scene_from_toml

pytestmark = pytest.mark.filterwarnings("ignore:Aligning")     # colour-science's notices
trapezoid = getattr(np, "trapezoid", None) or np.trapz
# The tests that compare with colour-science share one xdist worker: its import costs ~2
# CPU-seconds a process (matplotlib, for colour.plotting), and tbuffer itself no longer
# imports it once its data are in the cache folder (spectral.colour_data).
COLOUR_SCIENCE = pytest.mark.xdist_group("colour_science")


def cs():
    """colour-science, imported by the tests that use it (not at collection)."""
    import colour
    return colour


def shape_360_780():
    return cs().SpectralShape(360, 780, 1)


def xy_of_xyz(xyz) -> np.ndarray:
    """CIE xy chromaticity of XYZ (..., 3)."""
    xyz = np.asarray(xyz, np.float64)
    return xyz[..., :2] / xyz.sum(-1, keepdims=True)


def blackbody_xy(kelvin: float) -> np.ndarray:
    """colour-science's chromaticity of a Planck radiator (default CIE 1931 2-degree CMFs)."""
    return cs().XYZ_to_xy(cs().sd_to_XYZ(cs().sd_blackbody(kelvin, shape_360_780())))


def blackbody_luminance(kelvin: float) -> float:
    """Unnormalised Y of Planck's law at `kelvin` (colour-science's units; ratios only)."""
    return float(cs().sd_to_XYZ(cs().sd_blackbody(kelvin, shape_360_780()), k=1.0)[1])


def pixel_xyz(img) -> np.ndarray:
    return img.rgb.astype(np.float64) @ np.linalg.inv(sp.xyz_to_rgb_matrix()).T


def pixel_directions(scene) -> np.ndarray:
    return reference.camera_rays(scene.camera)


def sample_pixels(mask: np.ndarray, n: int = 12) -> list:
    ij = np.argwhere(mask)
    return [tuple(ij[k]) for k in np.linspace(0, len(ij) - 1, n).astype(int)]


# ----------------------------------------------------------------------------- spectral.py

@COLOUR_SCIENCE
def test_planck_matches_colour_science_inside_and_far_outside_the_visible():
    from colour.colorimetry.blackbody import planck_law
    lam = np.array([20.0, 100.0, 360.0, 555.0, 780.0, 3000.0, 20000.0])
    for kelvin in (1000.0, 5800.0, 30000.0):
        with np.errstate(over="ignore"):
            ref = planck_law(lam * 1e-9, kelvin)
        ours = np.exp(sp.log_planck(lam, kelvin))
        np.testing.assert_allclose(ours[ref > 0], ref[ref > 0], rtol=1e-10)
    # Far Wien tail: finite logarithm where the radiance itself underflows.
    assert np.isfinite(sp.log_planck(1.0, 1000.0)) and sp.log_planck(1.0, 1000.0) < -1e4


@COLOUR_SCIENCE
def test_blackbody_colour_matches_colour_science_and_light_rgb():
    for kelvin in (1500.0, 3000.0, 6504.0, 20000.0):
        xyz = sp.Spectrum(kelvin=kelvin).xyz()
        np.testing.assert_allclose(xy_of_xyz(xyz), blackbody_xy(kelvin), atol=1e-12)
        np.testing.assert_allclose(sp.rgb_of(sp.Spectrum(kelvin=kelvin).normalised().at(sp.WAVELENGTHS)),
                                   blackbody_rgb(kelvin), atol=1e-12)


def test_shifted_planck_is_planck_at_d_times_t():
    """Per unit wavelength D^5 P_T(D lambda) = P_{DT}(lambda); integrated, D^4."""
    lam = np.geomspace(10.0, 1e6, 20001)
    for d in (0.23, 1.0, 4.36):
        shifted = 5 * math.log(d) + sp.log_planck(d * lam, 5000.0)
        np.testing.assert_allclose(shifted, sp.log_planck(lam, d * 5000.0), rtol=1e-12, atol=1e-9)
        total = trapezoid(np.exp(shifted), lam) / trapezoid(np.exp(sp.log_planck(lam, 5000.0)), lam)
        assert total == pytest.approx(d ** 4, rel=1e-4)


@COLOUR_SCIENCE
def test_sigmoid_polynomial_matches_colour_science_jakob_2019():
    from colour.recovery import sd_Jakob2019
    c = (-9e-05, 8.5e-02, -20.0)
    ref = sd_Jakob2019(c, shape_360_780())
    np.testing.assert_allclose(sp.sigmoid_polynomial(c, ref.wavelengths), ref.values, rtol=1e-12)
    far = sp.sigmoid_polynomial(c, np.array([5.0, 50.0, 5000.0, 50000.0]))
    assert np.all(far > 0) and np.all(far < 1) and np.all(np.isfinite(np.log(far)))


@COLOUR_SCIENCE
def test_white_is_rec709_white_and_reflectances_round_trip():
    white = sp.white()
    np.testing.assert_allclose(sp.rgb_of(white.at(sp.WAVELENGTHS)), 1.0, atol=1e-12)
    np.testing.assert_allclose(xy_of_xyz(white.xyz()),
                               cs().RGB_COLOURSPACES["sRGB"].whitepoint, atol=1e-4)
    for rgb in [(0.85, 0.75, 0.55), (0.8, 0.3, 0.3), (0.1, 0.9, 0.2), (0.3, 0.3, 0.8)]:
        coefficients, err = sp.reflectance(rgb)
        assert err < 1e-9
        rho = sp.sigmoid_polynomial(coefficients, sp.WAVELENGTHS)
        np.testing.assert_allclose(sp.rgb_of(rho * white.at(sp.WAVELENGTHS)), rgb, atol=1e-9)
        # Defined, bounded and smooth well outside the visible band.
        far = sp.sigmoid_polynomial(coefficients, np.geomspace(20.0, 20000.0, 50))
        assert np.all((far > 0) & (far < 1))
        # Close to colour-science's own Jakob 2019 recovery under the same illuminant.
        sd_white = cs().SpectralDistribution(dict(zip(sp.WAVELENGTHS, white.at(sp.WAVELENGTHS))))
        cmfs = cs().MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape_360_780())
        ref = cs().XYZ_to_sd(sp.rgb_to_xyz(rgb) / white.xyz()[1], method="Jakob 2019",
                               cmfs=cmfs, illuminant=sd_white)
        assert np.abs(ref.values - rho).max() < 0.02
    assert sp.reflectance((0.8, 0.8, 0.8))[0][:2] == (0.0, 0.0)       # grey: a constant
    np.testing.assert_allclose(sp.sigmoid_polynomial(sp.reflectance((0.8,) * 3)[0], [10.0, 1e5]), 0.8)


def test_light_spectra_reproduce_the_light_rgb():
    from tbuffer.scene import Light
    for light in (Light("camera", np.zeros(3), np.array([100.0, 100.0, 100.0])),
                  Light("camera", np.zeros(3), np.array([30.0, 12.0, 3.0])),
                  Light("camera", np.zeros(3), np.array([7.0]), blackbody=2700.0)):
        key, k = sp.light_spectrum(light)
        np.testing.assert_allclose(k * sp.rgb_of(sp.shape_of(key).at(sp.WAVELENGTHS)),
                                   light_rgb(light), rtol=1e-9)


def test_tables_match_direct_integration():
    scene = tbuffer.load_scene("spheres")                  # 3 colours, light in another frame
    scene.lights[0].blackbody, scene.lights[0].intensity = 2500.0, np.array([100.0])
    tables = sp.build_doppler_tables(scene)
    assert tables.info["cross_frame"] and tables.n_spectra == 2
    colors = np.unique(np.array([o.material.color for o in scene.objects]), axis=0)
    light = sp.shape_of(("blackbody", 2500.0))
    rng = np.random.default_rng(7)
    err_same, err_cross = [], []
    for _ in range(150):
        m = int(rng.integers(len(colors)))
        rho = sp.reflectance_spectrum(colors[m])
        u, w = rng.uniform(-tables.u_max, tables.u_max), rng.uniform(-1.4, 1.4)
        ref = sp.log_xyz_shifted(rho, light, math.exp(u), searchlight=False)
        err_same.append(np.abs(tables.lookup(m, 1, u) - ref).max())
        ref = sp.log_xyz_shifted(rho, light, math.exp(u), math.exp(w), searchlight=False)
        err_cross.append(np.abs(tables.lookup(m, 1, u, w) - ref).max())
    assert max(err_same) < 3e-4                            # relative error of X, Y, Z
    assert np.median(err_cross) < 1e-3 and max(err_cross) < 2e-2
    np.testing.assert_allclose(tables.rest_log_xyz(0, 1),
                               sp.log_xyz_shifted(sp.reflectance_spectrum(colors[0]), light, 1.0),
                               atol=1e-5)


# ----------------------------------------------------------------------------- renderer

GREY_PLANE = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 60.0
width = 48
height = 48
time = {time}
[render]
ambient = 0.0
doppler = {doppler}
searchlight = {searchlight}
[[frames]]
name = "ship"
beta = [{bx}, 0.0, {bz}]
[[frames]]
name = "lamp"
beta = [{lx}, 0.0, 0.0]
[[objects]]
shape = "plane"
frame = "{plane_frame}"
center = [0.0, 0.0, {pz}]
normal = [0.0, 0.0, 1.0]
size = [12.0, 12.0]
color = [0.5, 0.5, 0.5]
[[lights]]
frame = "{light_frame}"
position = [0.3, 0.5, {lz}]
blackbody = {kelvin}
intensity = 10.0
"""


def grey_plane(tmp_path, doppler=True, searchlight=True, bx=0.0, bz=0.0, lx=0.0,
               plane_frame="ship", light_frame="ship", kelvin=5000.0, name="s.toml"):
    gamma = 1.0 / math.sqrt(1.0 - bx * bx - bz * bz)
    text = GREY_PLANE.format(time=0.0, doppler=str(doppler).lower(),
                             searchlight=str(searchlight).lower(), bx=bx, bz=bz, lx=lx,
                             plane_frame=plane_frame, light_frame=light_frame, kelvin=kelvin,
                             pz=-6.0 * (gamma if plane_frame == "ship" else 1.0),
                             lz=-3.0 * (gamma if light_frame == "ship" else 1.0))
    return scene_from_toml(text, tmp_path, name)


def light_doppler(scene, img) -> np.ndarray:
    """D_L per pixel, computed directly: photon displacement from the retarded emission event
    to the hit event, its time component in the surface frame over that in the light frame."""
    d = pixel_directions(scene)
    s = np.where(img.covered, img.z, 0.0).astype(np.float64)
    x, t = scene.camera.position + s[..., None] * d, scene.camera.time - s
    light = scene.lights[0]
    beta_l = scene.frames[scene.frame_index(light.frame)].beta
    beta_p = scene.frames[scene.frame_index(scene.objects[0].frame)].beta
    x_l, _ = reference.boost(x, t, beta_l)
    photon = x_l - light.position
    dt_l = np.linalg.norm(photon, axis=-1)
    photon_s, dt_s = reference.unboost(photon, dt_l, beta_l)
    _, dt_p = reference.boost(photon_s, dt_s, beta_p)
    return dt_p / dt_l


@COLOUR_SCIENCE
@pytest.mark.parametrize("bx, bz", [(0.0, 0.6), (0.0, -0.6), (0.7, 0.0)])
def test_grey_surface_under_blackbody_at_rest_with_it_looks_like_blackbody_at_d_t(
        renderer, tmp_path, save_on_failure, bx, bz):
    kelvin = 5000.0
    scene = grey_plane(tmp_path, bx=bx, bz=bz)
    rest = renderer.render(grey_plane(tmp_path, doppler=False, searchlight=False, bx=bx, bz=bz,
                                      name="r.toml"))
    img = renderer.render(scene)
    shift = renderer.render(grey_plane(tmp_path, searchlight=False, bx=bx, bz=bz, name="o.toml"))
    save_on_failure(("searchlight", img))
    lit = img.covered & (rest.rgb.sum(-1) > 0)
    assert lit.mean() > 0.2
    d = img.extra["D"]
    expected_d = reference.doppler(pixel_directions(scene), scene.frames[1].beta)
    np.testing.assert_allclose(d[img.covered], expected_d[img.covered], rtol=1e-5)
    assert np.all(d[~img.covered] == 0.0)
    xyz, xyz_rest, xyz_shift = pixel_xyz(img), pixel_xyz(rest), pixel_xyz(shift)
    for i, j in sample_pixels(lit):
        dt = float(d[i, j]) * kelvin
        np.testing.assert_allclose(xy_of_xyz(xyz[i, j]), blackbody_xy(dt), atol=1e-4)
        np.testing.assert_allclose(xy_of_xyz(xyz_shift[i, j]), blackbody_xy(dt), atol=1e-4)
        # Searchlight: D^5 rho P_T(D lambda) = rho P_{DT}(lambda), so Y scales as Y(P_DT)/Y(P_T).
        ratio = blackbody_luminance(dt) / blackbody_luminance(kelvin)
        assert xyz[i, j, 1] / xyz_rest[i, j, 1] == pytest.approx(ratio, rel=1e-3)
        # Shift only: the luminance at rest is kept.
        assert xyz_shift[i, j, 1] / xyz_rest[i, j, 1] == pytest.approx(1.0, rel=1e-4)


@COLOUR_SCIENCE
@pytest.mark.parametrize("plane_frame, light_frame, bx, lx", [
    ("camera", "lamp", 0.0, 0.7),        # surface at rest, lamp flying past: D = 1, D_L != 1
    ("ship", "camera", 0.6, 0.0),        # surface flying, lamp at rest in S: both shifts
])
def test_light_in_another_frame_is_doppler_shifted_onto_the_surface(
        renderer, tmp_path, save_on_failure, plane_frame, light_frame, bx, lx):
    kelvin = 4000.0
    kw = dict(plane_frame=plane_frame, light_frame=light_frame, bx=bx, lx=lx, kelvin=kelvin)
    rest = renderer.render(grey_plane(tmp_path, doppler=False, searchlight=False, name="r.toml",
                                      **kw))
    scene = grey_plane(tmp_path, **kw)
    img = renderer.render(scene)
    save_on_failure(("cross", img))
    lit = img.covered & (rest.rgb.sum(-1) > 0)
    total = img.extra["D"] * light_doppler(scene, img)       # the grey plane shows P at D D_L T
    assert np.ptp(total[lit]) > 0.05
    xyz, xyz_rest = pixel_xyz(img), pixel_xyz(rest)
    for i, j in sample_pixels(lit):
        t_eff = float(total[i, j]) * kelvin
        np.testing.assert_allclose(xy_of_xyz(xyz[i, j]), blackbody_xy(t_eff), atol=1e-4)
        ratio = blackbody_luminance(t_eff) / blackbody_luminance(kelvin)
        assert xyz[i, j, 1] / xyz_rest[i, j, 1] == pytest.approx(ratio, rel=1e-3)


# (cases on one xdist worker: they share the Doppler tables, built once a process)
@pytest.mark.xdist_group("doppler_beta_zero")
@pytest.mark.parametrize("name", ["teapot", "spheres", "doppler_lamps"])
@pytest.mark.parametrize("searchlight", [True, False])
def test_beta_zero_gives_the_non_doppler_image(renderer, name, searchlight):
    """At rest D = D_L = 1. Exact (to float rounding) where surfaces are grey or lights are
    white; a coloured surface under a coloured light would differ, spectrally, on purpose."""
    scene = tbuffer.load_scene(name, width=48, height=48)
    scene.render.ambient = 0.1
    for f in scene.frames:
        f.beta = np.zeros(3)
    scene.render.doppler = False
    plain = renderer.render(scene)
    scene.render.doppler, scene.render.searchlight = True, searchlight
    img = renderer.render(scene)
    np.testing.assert_allclose(img.rgb, plain.rgb, atol=2e-5 * float(plain.rgb.max()))
    np.testing.assert_array_equal(img.prim_id, plain.prim_id)
    np.testing.assert_allclose(img.extra["D"][img.covered], 1.0, rtol=1e-6)
    scene.render.shading = "flat"
    flat = renderer.render(scene)
    scene.render.doppler = False
    np.testing.assert_allclose(flat.rgb, renderer.render(scene).rgb, atol=1e-5)


def test_exr_has_the_d_channel(renderer, tmp_path):
    img = renderer.render(tbuffer.load_scene("doppler_lattice_05", width=40, height=32))
    img.save(tmp_path / "a.exr")
    back = read_exr(tmp_path / "a.exr")
    np.testing.assert_array_equal(back.extra["D"], img.extra["D"])
    assert back.extra["D"].dtype == np.float32
    d = back.extra["D"][back.covered]
    assert d.min() < 0.6 < 1.7 < d.max() < 1.74              # away and towards at 0.5c
    assert np.all(back.extra["D"][~back.covered] == 0.0)


def test_doppler_example_scenes(renderer):
    for name, searchlight in [("doppler_lattice_05", True), ("doppler_lattice_09", True),
                              ("doppler_lattice_09_shift_only", False), ("doppler_lamps", True)]:
        scene = tbuffer.load_scene(name, width=32, height=32)
        assert scene.render.doppler and scene.render.searchlight == searchlight
        img = renderer.render(scene)
        assert img.covered.any() and np.all(np.isfinite(img.rgb))
    away = renderer.render(tbuffer.load_scene("doppler_lattice_09_shift_only", width=48, height=48))
    right = away.obj_id == 1                                  # the receding lattice: red
    r, g, b = (away.rgb[right].mean(0))
    assert r > g > b


def test_auto_exposure_puts_the_log_average_at_middle_grey():
    rgb = np.zeros((4, 4, 3))
    rgb[0, :2] = 1e-3
    rgb[1, :2] = 1e3                                         # six decades
    stops = exposure_stops(rgb, "auto")
    assert 2.0 ** stops * 1.0 == pytest.approx(0.18)
    assert exposure_stops(rgb, 1.5) == 1.5


@pytest.mark.slow
def test_cli_says_which_preview_exposure_it_used(tmp_path, capsys):
    """(the CLI's main in process: what it prints, not the process, is the point)"""
    def run(*args):
        code = run_main("render", *args, "--width", "24", "--height", "24")
        return code, capsys.readouterr().err
    code, err = run("doppler_lattice_05", "-o", tmp_path / "a.png")
    assert code == 0, err
    assert "(auto" in err and "reinhard" in err
    code, err = run("doppler_lattice_05", "-o", tmp_path / "b.png", "--exposure", "2",
                    "--tonemap", "clip")
    assert "+2.00 stops (fixed)" in err and "tone map clip" in err


# ----------------------------------------------------------------------------- ray tracer

SATURATED = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 50.0
width = 56
height = 56
time = 9.0
[render]
ambient = 0.05
doppler = true
searchlight = {searchlight}
[[frames]]
name = "fast"
beta = [0.7, 0.0, 0.3]
[[frames]]
name = "slow"
beta = [-0.4, 0.2, 0.0]
[[objects]]
shape = "sphere"
frame = "fast"
center = [-1.6, 0.6, -9.0]
radius = 1.2
subdivisions = 3
color = [0.9, 0.1, 0.1]
[[objects]]
shape = "sphere"
frame = "slow"
center = [1.6, -0.4, -9.0]
radius = 1.2
subdivisions = 3
color = [0.1, 0.8, 0.3]
[[objects]]
shape = "plane"
center = [0.0, 0.0, -12.0]
normal = [0.0, 0.0, 1.0]
size = [30.0, 30.0]
color = [0.2, 0.3, 0.9]
[[lights]]
position = [2.0, 6.0, -4.0]
blackbody = 3000.0
intensity = 60.0
[[lights]]
frame = "fast"
position = [-4.0, -3.0, -5.0]
intensity = [30.0, 15.0, 5.0]
"""


# (cases on one xdist worker: they share the Doppler tables, built once a process)
@pytest.mark.xdist_group("doppler_colour_agreement")
@pytest.mark.parametrize("name, searchlight", [
    ("doppler_lattice_09", True), ("doppler_lamps", True), ("saturated", True),
    ("saturated", False)])
def test_both_renderers_agree_on_doppler_colour(renderer, tracer, tmp_path, save_on_failure,
                                                name, searchlight):
    """The T-Buffer's tables against the ray tracer's direct integration of the shifted
    spectra: same-frame and cross-frame lights, saturated colours, both modes."""
    from tbuffer.tools.diff import compare
    if name == "saturated":
        scene = scene_from_toml(SATURATED.format(searchlight=str(searchlight).lower()), tmp_path)
    else:
        scene = tbuffer.load_scene(name, width=56, height=56)
    fast = renderer.render(scene)
    ref = tracer.render(scene)
    save_on_failure(("tbuffer", fast))
    save_on_failure(("raytrace", ref))
    same = (fast.obj_id == ref.obj_id) & fast.covered     # (a plane's diagonal may differ in ID)
    assert same.sum() >= 0.99 * (fast.covered | ref.covered).sum()
    np.testing.assert_allclose(fast.extra["D"][same], ref.extra["D"][same], rtol=1e-5)
    assert np.all(ref.extra["D"][~ref.covered] == 0.0)
    scale = np.abs(ref.rgb[same]).max(-1, keepdims=True) + 1e-30
    err = np.abs(fast.rgb[same] - ref.rgb[same]).max(-1, keepdims=True) / scale
    assert np.median(err) < 1e-4 and np.percentile(err, 99) < 2e-3
    # Image metrics after one common exposure (the searchlight spans decades).
    k = 0.18 / float(np.median(ref.rgb[same] @ [0.2126, 0.7152, 0.0722]))
    a = tbuffer.Image(ref.rgb * k, ref.t, ref.z, ref.prim_id, ref.obj_id)
    b = tbuffer.Image(fast.rgb * k, fast.t, fast.z, fast.prim_id, fast.obj_id)
    metrics = compare(a, b)
    assert metrics["psnr"] > 60.0 and metrics["flip_mean"] < 0.01


MIRROR = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 8.0
width = 16
height = 16
time = 0.0
[render]
ambient = 0.0
doppler = true
searchlight = true
max_depth = 2
[[frames]]
name = "mirror"
beta = [0.0, 0.0, {beta}]
[[objects]]
shape = "plane"
frame = "mirror"
center = [0.0, 0.0, {mirror_z}]
normal = [0.0, 0.0, 1.0]
size = [60.0, 60.0]
reflectivity = 1.0
[[objects]]
shape = "plane"
center = [0.0, 0.0, 5.0]
normal = [0.0, 0.0, -1.0]
size = [60.0, 60.0]
color = [0.5, 0.5, 0.5]
[[lights]]
position = [0.0, 0.0, 3.0]
blackbody = {kelvin}
intensity = 10.0
"""


@COLOUR_SCIENCE
@pytest.mark.parametrize("beta", [0.5, -0.3])
def test_ray_tracer_mirror_moving_along_its_normal_doubles_the_doppler_shift(tracer, tmp_path,
                                                                            beta):
    """A grey wall at rest, seen in a mirror moving towards the camera along its normal:
    the reflected light is shifted by (1 + beta) / (1 - beta) (Einstein 1905, section 8), so
    the wall looks like a blackbody at that factor times T."""
    kelvin = 4000.0
    gamma = 1.0 / math.sqrt(1.0 - beta * beta)
    # The mirror is at z = -5 when the camera ray meets it, at t = -5.
    text = MIRROR.format(beta=beta, mirror_z=(-5.0 + 5.0 * beta) * gamma, kelvin=kelvin)
    img = tracer.render(scene_from_toml(text, tmp_path))
    centre = img.rgb[7:9, 7:9].reshape(-1, 3).astype(np.float64)
    assert np.all(img.obj_id[7:9, 7:9] == 0)
    factor = (1.0 + beta) / (1.0 - beta)
    xyz = centre @ np.linalg.inv(sp.xyz_to_rgb_matrix()).T
    for v in xyz:
        np.testing.assert_allclose(xy_of_xyz(v), blackbody_xy(factor * kelvin), atol=2e-4)
    # Searchlight: luminance Y(P_{D T}) / Y(P_T) times the rest luminance rho w k.
    rest = scene_from_toml(text.replace("doppler = true", "doppler = false")
                           .replace("searchlight = true", "searchlight = false"), tmp_path, "r.toml")
    y_rest = tracer.render(rest).rgb[7:9, 7:9].reshape(-1, 3).astype(np.float64) @ \
        np.linalg.inv(sp.xyz_to_rgb_matrix())[1]
    ratio = blackbody_luminance(factor * kelvin) / blackbody_luminance(kelvin)
    np.testing.assert_allclose(xyz[:, 1] / y_rest, ratio, rtol=2e-3)


def test_reflectance_fits_are_kept_on_disk_bit_for_bit(tmp_path, monkeypatch):
    """A fit is stored exactly (float.hex) in the cache folder; a later process (here: the
    in-memory caches cleared) reads the same bits without fitting, and a damaged entry is
    fitted again."""
    from tbuffer import spectral
    from tbuffer.cache import CACHE_ENV
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    spectral._fit_store.cache_clear()
    spectral.reflectance.cache_clear()
    try:
        rgb = (0.8, 0.3, 0.1)
        fitted = spectral.reflectance(rgb)
        assert fitted == spectral.fit_sigmoid(rgb)
        assert (tmp_path / "reflectances.json").exists()
        spectral._fit_store.cache_clear()          # a new process: the file read again
        spectral.reflectance.cache_clear()

        def no_fit(_):
            raise AssertionError("fitted again")
        monkeypatch.setattr(spectral, "fit_sigmoid", no_fit)
        assert spectral.reflectance(rgb) == fitted
        store, _, _ = spectral._fit_store()
        store.update({k: ["junk"] * 4 for k in store.load()})
        spectral._fit_store.cache_clear()
        spectral.reflectance.cache_clear()
        with pytest.raises(AssertionError, match="fitted again"):
            spectral.reflectance(rgb)
    finally:
        spectral._fit_store.cache_clear()
        spectral.reflectance.cache_clear()


@COLOUR_SCIENCE
def test_colour_science_data_are_kept_on_disk_bit_for_bit(tmp_path, monkeypatch):
    """cmfs(), the sRGB matrix and blackbody_rgb are colour-science's values bit for bit,
    stored exactly (float.hex) in the cache folder; a later process (here: the in-memory
    caches cleared) reads them without colour-science, and a damaged entry is computed
    again."""
    from tbuffer import lights, spectral
    from tbuffer.cache import CACHE_ENV, JsonStore
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    cached = (spectral.cmfs, spectral.xyz_to_rgb_matrix, lights.blackbody_rgb)

    def values():
        for f in cached:
            f.cache_clear()
        return [spectral.cmfs(), spectral.xyz_to_rgb_matrix(), lights.blackbody_rgb(3000.0)]
    try:
        first = values()
        cmfs = cs().MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy()
        expected = [cmfs.align(shape_360_780()).values,
                    cs().RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB]
        for got, want in zip(first, expected):
            assert got.dtype == np.float64 and np.array_equal(got, want)
        assert (tmp_path / "colour_data.json").exists()

        def no_compute(name, compute):
            raise AssertionError(f"{name} computed again")
        real = spectral.colour_data
        monkeypatch.setattr(spectral, "colour_data", lambda name, compute: real(
            name, lambda: no_compute(name, compute)))
        for a, b in zip(values(), first):
            assert a.tobytes() == b.tobytes()
        store = JsonStore("colour_data")
        store.update({k: {"shape": [3], "values": ["junk"]} for k in store.load()})
        with pytest.raises(AssertionError, match="computed again"):
            values()
    finally:
        for f in cached:
            f.cache_clear()


def test_doppler_tables_are_kept_on_disk_bit_for_bit(tmp_path, monkeypatch):
    """The renderers' Doppler tables (spectral.cached_doppler_tables) are
    build_doppler_tables' bit for bit; a later process reads the same bits without
    building, a change of the tables' key (a colour) builds, a damaged file is built again,
    and past TABLES_ON_DISK_BYTES the least recently used sets go. (The tables with fewer
    nodes, ~10x quicker to build: what is stored and read back is whatever the build gives.)"""
    import dataclasses
    import functools
    from tbuffer import spectral
    from tbuffer.cache import CACHE_ENV
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    real_build = functools.partial(spectral.build_doppler_tables, nodes1=129, nodes2=25)
    monkeypatch.setattr(spectral, "build_doppler_tables", real_build)
    scene = tbuffer.load_scene("spheres")        # 3 colours, a light in another frame
    built = sp.build_doppler_tables(scene, extra_colors=[[0.2, 0.4, 0.6]])

    def assert_same(a, b):
        for f in dataclasses.fields(sp.DopplerTables):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, np.ndarray):
                assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
            else:
                assert type(x) is type(y) and x == y, f.name
    assert_same(sp.cached_doppler_tables(scene, [[0.2, 0.4, 0.6]]), built)
    files = list((tmp_path / "doppler_tables").glob("*.npz"))
    assert len(files) == 1

    def no_build(*args, **kwargs):
        raise AssertionError("built again")
    monkeypatch.setattr(spectral, "build_doppler_tables", no_build)
    assert_same(sp.cached_doppler_tables(scene, [[0.2, 0.4, 0.6]]), built)
    with pytest.raises(AssertionError, match="built again"):
        sp.cached_doppler_tables(scene, [[0.2, 0.4, 0.7]])
    files[0].write_bytes(files[0].read_bytes()[:100])
    with pytest.raises(AssertionError, match="built again"):
        sp.cached_doppler_tables(scene, [[0.2, 0.4, 0.6]])
    monkeypatch.setattr(spectral, "build_doppler_tables", real_build)
    assert_same(sp.cached_doppler_tables(scene, [[0.2, 0.4, 0.6]]), built)
    monkeypatch.setattr(spectral, "TABLES_ON_DISK_BYTES", files[0].stat().st_size)
    other = sp.cached_doppler_tables(scene)
    assert [p.name for p in (tmp_path / "doppler_tables").glob("*.npz")] != [files[0].name]
    assert len(list((tmp_path / "doppler_tables").glob("*.npz"))) == 1
    assert_same(sp.cached_doppler_tables(scene), other)
