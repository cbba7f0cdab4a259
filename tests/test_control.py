"""Models, LQR, the delayed Kalman predictor, saturation, collision avoidance, trajectories."""

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from acouman.control import (
    DelayedKalmanPredictor,
    SphereController,
    SphereControllerConfig,
    dlqr_gain,
    double_link,
    hold,
    infinity,
    r_for_no_saturation,
    repulsion,
    saturate_2d,
    steady_state_gain,
    switching,
)
from acouman.control.kalman import THESIS_V, THESIS_W_AMPLITUDE
from acouman.control.lqr import step_peak_input
from acouman.errors import ConfigError
from acouman.models import SPHERE_AMPLITUDE, SPHERE_GRADIENT

from .conftest import TOL_CONTROL


def test_thesis_parameters_in_si_units():
    # 134 mm/s^2 per kPa and -0.122 mm/s^2 per kPa^2/m (4.3.1)
    assert SPHERE_AMPLITUDE.g == pytest.approx(1.34e-4)
    assert SPHERE_GRADIENT.g == pytest.approx(-1.22e-10)
    assert (SPHERE_AMPLITUDE.d, SPHERE_GRADIENT.d) == (2.48, 2.20)


def test_zoh_discretisation_matches_scipy():
    m = SPHERE_AMPLITUDE
    Ad, Bd = m.discrete
    ref = scipy.signal.cont2discrete((m.A, m.B, m.C, np.zeros((1, 1))), m.Ts, method="zoh")
    assert np.allclose(Ad, ref[0]) and np.allclose(Bd, ref[1])


def test_dlqr_agrees_with_the_riccati_equation():
    m = SPHERE_GRADIENT
    Q, R = np.diag([1e6, 1e7]), 1e-14
    K = dlqr_gain(m, Q, R)
    Ad, Bd = m.discrete
    S = scipy.linalg.solve_discrete_are(Ad, Bd, Q, np.array([[R]]))
    Kref = np.linalg.solve(Bd.T @ S @ Bd + R, Bd.T @ S @ Ad)
    assert np.allclose(K, Kref, rtol=TOL_CONTROL["dlqr_vs_riccati"])


def test_zoh_and_dlqr_equal_python_controls():
    """AxisModel.discrete and dlqr_gain (SciPy, without python-control's import cost) against
    python-control's sample_system and dlqr, for every shipped model and a few weights."""
    import control

    from acouman import models

    shipped = [v for v in vars(models).values() if isinstance(v, models.AxisModel)]
    assert len(shipped) >= 4
    for m in shipped:
        sysd = control.sample_system(control.ss(m.A, m.B, m.C, 0.0), m.Ts, method="zoh")
        Ad, Bd = m.discrete
        assert np.allclose(Ad, sysd.A, rtol=1e-12, atol=0) and np.allclose(Bd, sysd.B, rtol=1e-12, atol=0)
        for Q, R in ((np.diag([1e6, 1e7]), 1.0), (np.diag([1.0, 10.0]), 1e-3), (np.eye(2), 1e-9)):
            K = dlqr_gain(m, Q, R)
            Kref, _, _ = control.dlqr(Ad, Bd, Q, R)
            assert np.allclose(K, Kref, rtol=1e-12, atol=0), (m.name, Q, R)  # measured: equal


@pytest.mark.parametrize("model, u_max", [(SPHERE_AMPLITUDE, 1700.0), (SPHERE_GRADIENT, 1e9)])
def test_r_rule_no_saturation_below_10_mm(model, u_max):
    R = r_for_no_saturation(model, u_max, 0.010)
    assert step_peak_input(model, dlqr_gain(model, R=R), 0.010) <= u_max * (1 + TOL_CONTROL["r_rule_peak"])
    assert step_peak_input(model, dlqr_gain(model, R=R), 0.012) > u_max  # and no slack beyond
    assert step_peak_input(model, dlqr_gain(model, R=R / 2), 0.010) > u_max


def test_saturation_2d_keeps_direction():
    u = np.array([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0]])
    s = saturate_2d(u, 1.0)
    assert np.linalg.norm(s[0]) <= 1.0 and np.allclose(s[0] / np.linalg.norm(s[0]), [0.6, 0.8])
    assert np.allclose(s[1:], u[1:])


def test_repulsion_is_inverse_square_and_symmetric():
    p = np.array([[0.0, 0.0], [0.01, 0.0], [0.0, 0.5]])
    f = repulsion(p, 2.0, active=np.array([True, True, False]))
    assert f[0] == pytest.approx([-2.0 / 0.01**2, 0.0])
    assert np.allclose(f[0], -f[1]) and np.allclose(f[2], 0)


def test_kalman_gain_matches_control_dlqe():
    import control

    Ad, _ = SPHERE_AMPLITUDE.discrete
    M, P = steady_state_gain(SPHERE_AMPLITUDE, THESIS_W_AMPLITUDE, THESIS_V)
    _, P2, _ = control.dlqe(Ad, np.eye(2), SPHERE_AMPLITUDE.C, THESIS_W_AMPLITUDE, THESIS_V)
    assert np.allclose(P, P2, rtol=TOL_CONTROL["dlqe"])
    with pytest.raises(ConfigError, match="positive semi-definite"):
        steady_state_gain(SPHERE_AMPLITUDE, -np.eye(2), 1.0)


def test_predictor_compensates_the_two_period_delay(rng):
    """On the exact model with noise-free measurements, the prediction is the current state."""
    m = SPHERE_AMPLITUDE
    Ad, Bd = m.discrete
    kf = DelayedKalmanPredictor(m, THESIS_W_AMPLITUDE, THESIS_V, n_objects=1, delay=2)
    x = np.zeros((2, 2))  # axes x, y: [v, x]
    x[:, 1] = [0.01, -0.02]
    hist = []
    errs_pred, errs_raw = [], []
    for k in range(300):
        hist.append(x[:, 1].copy())
        y = hist[-3] if len(hist) >= 3 else np.full(2, np.nan)
        est = kf.update(y[None, :])
        u = 300.0 * np.array([np.sin(0.05 * k), np.cos(0.03 * k)])
        kf.push_input(u[None, :])
        if k > 100:
            errs_pred.append(np.abs(est[0, :, 1] - x[:, 1]).max())
            errs_raw.append(np.abs(y - x[:, 1]).max())
        x = (Ad @ x.T).T + np.outer(u, Bd[:, 0])
    assert max(errs_pred) < TOL_CONTROL["predictor_exact_m"] < min(errs_raw)


def test_controller_targets_amplitude_mode():
    c = SphereController(2, SphereControllerConfig(mode="amplitude", repulsion=0.0))
    y = np.array([[0.0, 0.0], [0.03, 0.0]])
    for _ in range(3):
        t = c.control(y, y + [[0.005, 0.0], [0.0, 0.0]], np.zeros((2, 2)))
    assert t.mode == "amplitude" and t.points.shape == (2, 3)
    assert np.all(t.amplitudes <= 2500) and np.all(t.amplitudes >= 800)
    # ball 0 must move +x: its high-pressure point sits on its -x side (4.14-4.15)
    assert t.points[0, 0] < 0.0 and abs(t.points[0, 1]) < TOL_CONTROL["on_axis_m"]
    assert t.amplitudes[0] > t.amplitudes[1]


def test_controller_releases_a_lost_ball():
    c = SphereController(2, SphereControllerConfig(lost_after=3))
    y = np.array([[0.0, 0.0], [0.03, 0.0]])
    for _ in range(3):
        c.control(y, y, np.zeros((2, 2)))
    lost = y.copy()
    lost[1] = np.nan
    for _ in range(3):
        t = c.control(lost, y, np.zeros((2, 2)))
    assert t.objects.tolist() == [0] and np.all(t.u[1] == 0)


def test_trajectories():
    inf = infinity(3, 0.04, 0.04, 20.0)
    p = inf(0.0)
    assert p[0] == pytest.approx([0.04, 0.0])
    th = 2 * np.pi / 3
    assert p[1] == pytest.approx([0.04 * np.cos(th), 0.04 * np.sin(2 * th)])
    assert np.allclose(inf(20.0), p)  # periodic
    v = inf.velocity(1.0)
    assert np.allclose(v, (inf(1.0 + 1e-6) - inf(1.0 - 1e-6)) / 2e-6, atol=TOL_CONTROL["velocity_fd_m_s"])
    dl = double_link(3, 0.03, 0.02, 60.0)
    for t in (0.0, 7.3, 21.0):
        q = dl(t)
        centre = q.mean(axis=0)
        d = np.linalg.norm(q - centre, axis=1)
        assert np.allclose(d, 0.02)  # a regular polygon about the first link's end
    sw = switching([(0.0, hold(3)), (10.0, inf)], blend=0.0)
    assert np.allclose(sw(5.0), hold(3)(0.0)) and np.allclose(sw(12.0), inf(12.0))
    smooth = switching([(0.0, hold(3)), (10.0, inf)], blend=4.0)
    assert np.allclose(smooth(10.0), hold(3)(0.0)) and np.allclose(smooth(14.5), inf(14.5))
    steps = np.array([np.abs(smooth(t + 0.04) - smooth(t)).max() for t in np.arange(9.0, 15.0, 0.04)])
    assert steps.max() < 0.002  # no jump at the switch
    with pytest.raises(ConfigError):
        switching([(1.0, inf)])


def test_a_gain_too_small_to_steer_is_a_config_error_in_one_line():
    """A positive gain of 2e-207 passes the model's checks, but no Riccati solution exists in
    floating point: a ConfigError naming the model, not a LinAlgError (found by the broken
    rig.toml fuzzing)."""
    import warnings

    from acouman.control.lqr import dlqr_gain
    from acouman.errors import ConfigError
    from acouman.models import AxisModel

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # and no warning on the way
        with pytest.raises(ConfigError, match="sphere: no LQR gain for d = 2.2, g = 2.14921e-207"):
            dlqr_gain(AxisModel(2.2, 2.1492088966942693e-207, name="sphere"))
