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


def test_a_velocity_per_row_gives_each_row_the_bits_of_its_own_call():
    """object_from_camera with beta (F, 3) (frame_setup.frame_events: every frame of a frame
    at once) computes what F calls with one velocity each would, to the bit: at rest,
    with origins and origin times, signed zeros and magnitudes far apart."""
    rows = 4000
    beta = rng.uniform(-0.57, 0.57, size=(rows, 3))
    beta[::5] = 0.0                                   # frames at rest
    beta[1::7, 1:] = 0.0                              # boosts along one axis
    origin = rng.normal(size=(rows, 3)) * 10.0 ** rng.integers(-3, 7, size=(rows, 1))
    origin[::3] = 0.0
    origin_time = rng.normal(size=rows) * 100.0
    origin_time[::2] = 0.0
    origin_time[::6] = -0.0
    x = rng.normal(size=(rows, 3)) * 10.0 ** rng.integers(-3, 7, size=(rows, 1))
    x[::11] = -0.0
    t = rng.normal(size=rows) * 10.0 ** rng.integers(-3, 7, size=rows)
    t[::13] = -0.0
    for c in (1.0, 2.5):
        xs, ts = rel.object_from_camera(x, t, beta, c, origin, origin_time)
        for i in range(0, rows, 7):
            xo, to = rel.object_from_camera(x[i], t[i], beta[i], c,
                                            origin[i] if origin[i].any() else None,
                                            float(origin_time[i]))
            assert xs[i].tobytes() == np.asarray(xo).tobytes(), i
            assert ts[i].tobytes() == np.asarray(to).tobytes(), i


@pytest.mark.parametrize("beta, beta_frame, expected", [
    ((0.0, 0.0, 0.0), (0.8, 0.0, 0.0), (-0.8, 0.0, 0.0)),        # at rest in S
    ((0.8, 0.0, 0.0), (0.8, 0.0, 0.0), (0.0, 0.0, 0.0)),         # at rest in the frame
    ((0.6, 0.0, 0.0), (-0.6, 0.0, 0.0), (1.2 / 1.36, 0.0, 0.0)), # collinear: Einstein's sum
    ((0.0, 0.6, 0.0), (0.8, 0.0, 0.0), (-0.8, 0.36, 0.0)),       # across: u_y / gamma
])
def test_velocity_in_frame_is_the_relativistic_velocity_addition(beta, beta_frame, expected):
    from tbuffer.relativity import velocity_in_frame
    for c in (1.0, 3.0):
        np.testing.assert_allclose(velocity_in_frame(beta, beta_frame, c),
                                   c * np.array(expected), atol=1e-15 * c)


def test_shadow_worldlines_move_with_the_frame_at_any_origin_time():
    """worldlines_in_light_frame: each point's light-frame event at rest time 1 lies on its
    worldline (x0 + (t - t0) v), and at an origin time of 1e19 (where a difference of two
    events along the worldline is 0 / 0) the velocity is still the frame's, finite."""
    import warnings
    from types import SimpleNamespace
    from tbuffer.pipeline.shadows import worldlines_in_light_frame
    from tbuffer.relativity import camera_from_object, object_from_camera
    x_rest = np.array([[0.5, -1.0, 2.0], [3.0, 0.25, -1.5]])
    beta, beta_light = np.array([0.7, 0.2, 0.0]), np.array([-0.3, 0.0, 0.4])
    frame = SimpleNamespace(origin=np.array([1.0, 2.0, 0.0]), origin_time=0.5)
    light = SimpleNamespace(origin=None, origin_time=-2.0)
    x0, t0, v = worldlines_in_light_frame(x_rest, beta, beta_light, 1.0, frame, light)
    x_s, t_s = camera_from_object(x_rest, np.ones(2), beta, 1.0, frame.origin, frame.origin_time)
    x1, t1 = object_from_camera(x_s, t_s, beta_light, 1.0, light.origin, light.origin_time)
    np.testing.assert_allclose(x0 + (t1 - t0)[:, None] * v, x1, atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")           # no divide-by-zero on the way
        far = SimpleNamespace(origin=None, origin_time=1.8e19)
        _, _, v_far = worldlines_in_light_frame(x_rest, beta, beta_light, 1.0, far, light)
    assert np.isfinite(v_far).all()
    np.testing.assert_array_equal(v_far, v)
