"""Closed forms of docs/conventions.md ("Physics") for tbuffer.relativity."""
import numpy as np
import pytest

from tbuffer import relativity as rel
from tbuffer.errors import SceneError

rng = np.random.default_rng(1)


def random_beta(speed):
    v = rng.normal(size=3)
    return speed * v / np.linalg.norm(v)


def test_anchor_values_at_0_9c():
    beta = np.array([0.9, 0.0, 0.0])
    assert rel.gamma_of(beta) == pytest.approx(2.2942, abs=1e-4)
    # head-on: looking along -x at a source approaching along +x... d.beta = -0.9
    assert rel.doppler_factor(np.array([-1.0, 0, 0]), beta) == pytest.approx(4.3589, abs=1e-4)
    assert rel.doppler_factor(np.array([0.0, 0, -1]), beta) == pytest.approx(1 / 2.2942, abs=1e-4)
    assert rel.doppler_factor(np.array([1.0, 0, 0]), beta) == pytest.approx(1 / 4.3589, abs=1e-4)


@pytest.mark.parametrize("speed", [0.0, 0.3, 0.9, 0.999])
def test_inverse_round_trip(speed):
    beta = random_beta(speed)
    x = rng.normal(size=(50, 3)) * 10
    t = rng.normal(size=50) * 10
    xo, to = rel.object_from_camera(x, t, beta, c=2.0)
    xb, tb = rel.camera_from_object(xo, to, beta, c=2.0)
    np.testing.assert_allclose(xb, x, atol=1e-9 * (1 + 1000 * speed))
    np.testing.assert_allclose(tb, t, atol=1e-9 * (1 + 1000 * speed))


def test_event_matrix_matches_transform_and_keeps_interval():
    beta = random_beta(0.8)
    m = rel.event_matrix(beta, c=1.0)
    x, t = rng.normal(size=3), 0.7
    xo, to = rel.object_from_camera(x, t, beta)
    np.testing.assert_allclose(m @ np.append(x, t), np.append(xo, to), atol=1e-12)
    interval = t**2 - x @ x
    assert to**2 - xo @ xo == pytest.approx(interval, abs=1e-9)


def test_pure_x_boost_is_paper_eq1():
    b = 0.6
    g = 1 / np.sqrt(1 - b * b)
    xo, to = rel.object_from_camera(np.array([2.0, 3.0, 4.0]), 5.0, [b, 0, 0])
    np.testing.assert_allclose(xo, [g * (2 - b * 5), 3, 4])
    assert to == pytest.approx(g * (5 - b * 2))


@pytest.mark.parametrize("speed", [0.5, 0.9, 0.99])
def test_backward_ray_direction_is_null_line_and_doppler(speed):
    beta = random_beta(speed)
    d = rng.normal(size=(20, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    s = 3.0
    # Transform two events on the null line and compare with D'.
    x0, t0 = np.zeros(3), 1.0
    xa, ta = rel.object_from_camera(x0, t0, beta)
    xb, tb = rel.object_from_camera(x0 + s * d, t0 - s, beta)
    dp = rel.ray_direction_in_frame(d, beta)
    np.testing.assert_allclose(xb - xa, s * dp, atol=1e-9)
    np.testing.assert_allclose(ta - tb, s * np.linalg.norm(dp, axis=1), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(dp, axis=1), 1 / rel.doppler_factor(d, beta), rtol=1e-12)


@pytest.mark.parametrize("speed", [0.2, 0.9])
def test_einstein_aberration_along_beta(speed):
    beta = np.array([0.0, 0.0, speed])
    theta = np.linspace(0.01, np.pi - 0.01, 30)
    d = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    n = rel.ray_direction_in_frame(d, beta)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(n[:, 2], rel.aberrate_cos(np.cos(theta), speed), atol=1e-12)
    np.testing.assert_allclose(rel.camera_direction_from_object(n, beta), d, atol=1e-12)


@pytest.mark.parametrize("bad", [[1.0, 0, 0], [0.6, 0.6, 0.6], [np.nan, 0, 0], [0.1, 0.2]])
def test_bad_beta_rejected(bad):
    with pytest.raises(SceneError):
        rel.check_beta(bad)
