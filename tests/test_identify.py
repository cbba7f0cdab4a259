"""Identification and tuning helpers (thesis 4.3)."""

import json

import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm

from acouman.control.identify import (
    IdentificationError,
    discrete_process_noise,
    identify_axis,
    innovation_whiteness,
)
from acouman.control.models import SPHERE_AMPLITUDE, SPHERE_GRADIENT, AxisModel


def test_van_loan_equals_numerical_integration():
    m = SPHERE_AMPLITUDE
    q = 3.7e-3
    W = discrete_process_noise(m, q)
    G = np.array([[1.0], [0.0]])
    ref, _ = quad_vec(lambda t: expm(m.A * t) @ G @ G.T * q @ expm(m.A.T * t), 0.0, m.Ts, epsabs=1e-16)
    assert np.allclose(W, ref, rtol=1e-9, atol=1e-18)
    assert np.allclose(W, W.T) and np.linalg.eigvalsh(W).min() >= 0


def test_identification_recovers_an_exact_model():
    """Closed-loop data (60 s, 6 axes) from the exact discrete model with the thesis's noise:
    the steady-state gain g/d within 2 %; d and g themselves move together and scatter by up
    to 14 % from seed to seed at this noise and length (measured), so they are held to 15 %."""
    m = AxisModel(2.2, -1.22e-10)
    Ad, Bd = m.discrete
    rng = np.random.default_rng(0)
    T, S = 1500, 6
    u, y = np.zeros((T, S)), np.zeros((T, S))
    x = np.zeros((S, 2))
    for k in range(T):
        ref = 0.03 * np.sin(2 * np.pi * k * 0.04 / 20 + np.arange(S))
        uk = np.clip(-(-36530804657 * x[:, 0] - 1e11 * (x[:, 1] - ref)), -1e9, 1e9)
        u[k], y[k] = uk, x[:, 1] + rng.normal(0, 1.08e-3, S)
        x = (Ad @ x.T).T + np.outer(uk, Bd[:, 0])
    fit = identify_axis(y, u, d0=1.5, g0=-1e-10)
    assert fit.g / fit.d == pytest.approx(-1.22e-10 / 2.2, rel=0.02)
    assert fit.d == pytest.approx(2.2, rel=0.15) and fit.g == pytest.approx(-1.22e-10, rel=0.15)


def test_bad_data_is_refused():
    with pytest.raises(IdentificationError, match="too little data"):
        identify_axis(np.zeros((20, 1)), np.ones((20, 1)))
    with pytest.raises(IdentificationError, match="no excitation"):
        identify_axis(np.random.default_rng(0).normal(size=(400, 2)), np.ones((400, 2)))


def test_whiteness_measure():
    rng = np.random.default_rng(1)
    white = rng.normal(size=5000)
    coloured = np.convolve(white, np.ones(10) / 10, mode="same")
    # a 10-sample moving average: autocorrelation 1 - k/10, so the mean over lags 1..20 is 0.225
    assert innovation_whiteness(white) < 0.03
    assert innovation_whiteness(coloured) == pytest.approx(0.225, abs=0.02)


def test_cli_identify_on_a_sphere_log(tmp_path, capsys):
    from acouman.cli import main
    from acouman.runtime.simulate import load_run_config, simulate_spheres

    simulate_spheres(load_run_config(None, objects=2, trajectory="infinity", duration=20.0, mode="gradient"), tmp_path)
    code = main(["identify", str(tmp_path / "log.npz"), "--model", "sphere-gradient", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == 0 and d["d"] > 0 and d["g"] < 0 and d["windows"] >= 4
    code = main(["identify", str(tmp_path / "log.npz"), "--model", "sphere-amplitude"])
    assert code == 2 and "gradient run" in capsys.readouterr().err


def test_kalman_tuning_finds_the_true_process_noise_scale():
    """Data from the exact model driven by velocity noise of known intensity q: the whitest
    predictor is found within a factor of 10 of the true q."""
    from acouman.control.identify import tune_kalman, variance_at_rest

    m = SPHERE_GRADIENT
    q_true = 1e-4
    W = discrete_process_noise(m, q_true)
    Ad, Bd = m.discrete
    rng = np.random.default_rng(3)
    T, S, V = 3000, 4, 1.17e-6
    x = np.zeros((S, 2))
    hist, u = [], np.zeros((T, S))
    L = np.linalg.cholesky(W + 1e-30 * np.eye(2))
    for k in range(T):
        hist.append(x[:, 1].copy())
        uk = np.clip(3.6e10 * x[:, 0] + 1e11 * x[:, 1], -1e9, 1e9)  # keep them near the origin
        u[k] = uk
        x = (Ad @ x.T).T + np.outer(uk, Bd[:, 0]) + (L @ rng.normal(size=(2, S))).T
    hist = np.array(hist)
    y = np.full((T, S), np.nan)
    y[2:] = hist[:-2] + rng.normal(0, np.sqrt(V), (T - 2, S))  # two periods late
    res = tune_kalman(y, u, m, V, q_grid=np.logspace(-7, -1, 13))
    assert 1e-5 <= res["q"] <= 1e-3
    assert variance_at_rest(rng.normal(0, 1e-3, (500, 2)) + 0.01) == pytest.approx(1e-6, rel=0.1)


def test_cli_tune_kalman(tmp_path, capsys):
    from acouman.cli import main
    from acouman.runtime.simulate import load_run_config, simulate_spheres

    simulate_spheres(load_run_config(None, objects=1, trajectory="hold", duration=8.0), tmp_path)
    code = main(["tune", "kalman", str(tmp_path / "log.npz"), "--rest", str(tmp_path / "log.npz"), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == 0 and len(d["W"]) == 2 and d["V"] > 0 and 0 <= d["whiteness"] < 1
