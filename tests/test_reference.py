"""tbuffer.tools.reference, the independent physics the T-Buffer-only tests expect, against
numbers typed by hand; and tbuffer.relativity / tbuffer.camera (what the renderer uses)
against the reference."""
import ast
from pathlib import Path

import numpy as np
import pytest

from tbuffer import relativity as rel
from tbuffer.camera import camera_basis
from tbuffer.tools import reference as ref


def test_reference_imports_nothing_from_tbuffer():
    tree = ast.parse(Path(ref.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "relative import in reference.py"
            imported.add(node.module.split(".")[0])
    assert imported <= {"__future__", "math", "numpy"}, imported


def test_gamma_anchors():
    assert ref.gamma((0.9, 0, 0)) == pytest.approx(2.2941573387, abs=1e-10)
    assert ref.gamma((0.6, 0, 0)) == pytest.approx(1.25, abs=1e-15)
    assert ref.gamma((0.0, 0.48, 0.64)) == pytest.approx(5 / 3, abs=1e-14)      # |beta| = 0.8
    assert ref.gamma((0, 0, 0)) == 1.0


def test_boost_anchors():
    # beta = 0.6 x, gamma 1.25: x' = 1.25 (1 - 0.6 * 2), t' = 1.25 (2 - 0.6 * 1)
    x, t = ref.boost([1.0, 2.0, 3.0], 2.0, (0.6, 0, 0))
    np.testing.assert_allclose(x, [-0.25, 2.0, 3.0], atol=1e-14)
    assert t == pytest.approx(1.75, abs=1e-14)
    # beta = 0.8 y, gamma 5/3: y' = 5/3 (3 - 0.8 * 5) = -5/3, t' = 5/3 (5 - 0.8 * 3) = 13/3
    x, t = ref.boost([7.0, 3.0, 0.0], 5.0, (0, 0.8, 0))
    np.testing.assert_allclose(x, [7.0, -5 / 3, 0.0], atol=1e-14)
    assert t == pytest.approx(13 / 3, abs=1e-14)
    # c = 2, beta = 0.6 x (V = 1.2): x' = 1.25 (4 - 1.2), t' = 1.25 (1 - 4 * 1.2 / 4)
    x, t = ref.boost([4.0, 0.0, 0.0], 1.0, (0.6, 0, 0), c=2.0)
    np.testing.assert_allclose(x, [3.5, 0.0, 0.0], atol=1e-14)
    assert t == pytest.approx(-0.25, abs=1e-14)
    # oblique beta = (0.3, 0.4, 0), |beta| 0.5, gamma 1.1547005384: along beta at t = 0 the
    # event is stretched by gamma; across beta at t = 1 it moves by -gamma beta.
    x, t = ref.boost([3.0, 4.0, 0.0], 0.0, (0.3, 0.4, 0))
    np.testing.assert_allclose(x, [3.4641016151, 4.6188021535, 0.0], atol=1e-9)
    assert t == pytest.approx(-2.8867513459, abs=1e-9)
    x, t = ref.boost([4.0, -3.0, 0.0], 1.0, (0.3, 0.4, 0))
    np.testing.assert_allclose(x, [3.6535898385, -3.4618802154, 0.0], atol=1e-9)
    assert t == pytest.approx(1.1547005384, abs=1e-9)
    # unboost undoes it
    x0, t0 = ref.unboost(x, t, (0.3, 0.4, 0))
    np.testing.assert_allclose(x0, [4.0, -3.0, 0.0], atol=1e-14)
    assert t0 == pytest.approx(1.0, abs=1e-14)


def test_backward_ray_anchors():
    # beta = 0.6 x, looking down -z from the origin at t = 0: the event one unit back,
    # ((0, 0, -1), -1), boosts to x' = 1.25 (0 + 0.6) = 0.75, z' = -1.  |D'| = 1.25 = 1/D.
    x_from, t_from, dir_object = ref.backward_ray([0.0, 0.0, 0.0], 0.0, [[0.0, 0.0, -1.0]],
                                                  (0.6, 0, 0))
    np.testing.assert_allclose(x_from, 0.0, atol=0)
    assert t_from == 0.0
    np.testing.assert_allclose(dir_object, [[0.75, 0.0, -1.0]], atol=1e-14)
    # Transverse in S, the S' ray makes cos = 0.75 / 1.25 = 0.6 with beta (aberration).
    assert ref.aberrate_cos(0.0, 0.6) == pytest.approx(0.6, abs=1e-15)
    assert ref.aberrate_cos(0.5, 0.5) == pytest.approx(0.8, abs=1e-15)   # 1 / 1.25
    assert ref.aberrate_cos(-1.0, 0.9) == pytest.approx(-1.0, abs=1e-15)
    # camera_direction inverts it: the S' direction (0.6, 0, -0.8) is S-direction (0, 0, -1)
    np.testing.assert_allclose(ref.camera_direction([0.6, 0.0, -0.8], (0.6, 0, 0)),
                               [0.0, 0.0, -1.0], atol=1e-14)


def test_doppler_anchors():
    # head on (source approaching: backward ray against beta) sqrt(1.9 / 0.1) = sqrt(19)
    assert ref.doppler([1.0, 0, 0], (-0.9, 0, 0)) == pytest.approx(4.3588989435, abs=1e-9)
    # receding 1/sqrt(19), transverse (in S) 1/gamma = sqrt(0.19)
    assert ref.doppler([1.0, 0, 0], (0.9, 0, 0)) == pytest.approx(0.2294157339, abs=1e-9)
    assert ref.doppler([0, 0, -1.0], (0.9, 0, 0)) == pytest.approx(0.4358898944, abs=1e-9)


def test_pixel_ray_anchors():
    # origin, looking down -z, up y, fov 90 (tan 1): right = (1, 0, 0), up' = (0, 1, 0).
    d = ref.pixel_rays([0, 0, 0], [0, 0, -1], [0, 1, 0], 90.0, 4, 2)
    assert d.shape == (2, 4, 3)
    # pixel (0, 0): ((0.5/4*2 - 1) * 2, 1 - 0.5/2*2, -1) = (-1.5, 0.5, -1)
    np.testing.assert_allclose(d[0, 0], np.array([-1.5, 0.5, -1.0]) / np.sqrt(3.5), atol=1e-15)
    # pixel (3, 1): (1.5, -0.5, -1)
    np.testing.assert_allclose(d[1, 3], np.array([1.5, -0.5, -1.0]) / np.sqrt(3.5), atol=1e-15)
    y, x = np.mgrid[0:2, 0:4] + 0.5
    np.testing.assert_allclose(ref.pixel_of(d, [0, 0, 0], [0, 0, -1], [0, 1, 0], 90.0, 4, 2),
                               np.stack([x, y], axis=-1), atol=1e-12)


@pytest.mark.parametrize("beta", [(0.9, 0, 0), (0, 0, -0.99), (0.3, -0.5, 0.6)])
def test_renderer_relativity_agrees_with_the_reference(beta):
    rng = np.random.default_rng(1)
    x, t = rng.normal(size=(20, 3)) * 5, rng.normal(size=20) * 5
    for c in (1.0, 3.0):
        for mine, theirs in zip(rel.object_from_camera(x, t, beta, c), ref.boost(x, t, beta, c)):
            np.testing.assert_allclose(mine, theirs, atol=1e-12)


def test_renderer_camera_agrees_with_the_reference():
    args = ([0.3, 0.4, 1.0], [0.0, -1.0, -8.0], [0.1, 1.0, 0.0], 50.0, 64, 48)
    np.testing.assert_allclose(camera_basis(*args).pixel_directions(), ref.pixel_rays(*args),
                               atol=1e-14)
