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


@pytest.mark.parametrize("bad", [[1.0, 0, 0], [0.6, 0.6, 0.6], [np.nan, 0, 0], [0.1, 0.2]])
def test_bad_beta_rejected(bad):
    with pytest.raises(SceneError):
        rel.check_beta(bad)
