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
from acouman.models import SPHERE_AMPLITUDE, SPHERE_GRADIENT, AxisModel

from .conftest import TOL_IDENTIFY, colour_mask, crop, distance_to_curve, near, read_png

PARAMETERS = TOL_IDENTIFY["parameters"]


def test_van_loan_equals_numerical_integration():
    m = SPHERE_AMPLITUDE
    q = 3.7e-3
    W = discrete_process_noise(m, q)
    G = np.array([[1.0], [0.0]])
    ref, _ = quad_vec(lambda t: expm(m.A * t) @ G @ G.T * q @ expm(m.A.T * t), 0.0, m.Ts, epsabs=1e-16)
    assert np.allclose(W, ref, rtol=TOL_IDENTIFY["van_loan"], atol=TOL_IDENTIFY["van_loan_abs"])
    assert np.allclose(W, W.T) and np.linalg.eigvalsh(W).min() >= 0


def _closed_loop_data(seed: int, T: int = 1500, S: int = 6):
    """Closed-loop data (60 s, S axes) from the exact discrete gradient model with the thesis's
    measurement noise."""
    m = AxisModel(2.2, -1.22e-10)
    Ad, Bd = m.discrete
    rng = np.random.default_rng(seed)
    u, y = np.zeros((T, S)), np.zeros((T, S))
    x = np.zeros((S, 2))
    for k in range(T):
        ref = 0.03 * np.sin(2 * np.pi * k * 0.04 / 20 + np.arange(S))
        uk = np.clip(-(-36530804657 * x[:, 0] - 1e11 * (x[:, 1] - ref)), -1e9, 1e9)
        u[k], y[k] = uk, x[:, 1] + rng.normal(0, 1.08e-3, S)
        x = (Ad @ x.T).T + np.outer(uk, Bd[:, 0])
    return y, u


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_identification_recovers_an_exact_model(seed):
    """The prediction-error method recovers d and g within 5 % (measured: within 1 %) from a
    first guess 30 % off."""
    y, u = _closed_loop_data(seed)
    fit = identify_axis(y, u, d0=1.5, g0=-1e-10)
    assert fit.method == "pem"
    assert fit.d == pytest.approx(2.2, rel=PARAMETERS) and fit.g == pytest.approx(-1.22e-10, rel=PARAMETERS)
    assert 0 < fit.fit_percent < 100


def test_output_error_method_gets_the_gain_ratio():
    """The windowed output-error method fits g / d within 2 %; d and g themselves scatter up to
    about 8 % from seed to seed at this noise and length (measured), which is why it is not the
    default."""
    y, u = _closed_loop_data(0)
    fit = identify_axis(y, u, d0=1.5, g0=-1e-10, method="output-error")
    assert fit.g / fit.d == pytest.approx(-1.22e-10 / 2.2, rel=TOL_IDENTIFY["output_error_ratio"])
    assert fit.d == pytest.approx(2.2, rel=TOL_IDENTIFY["output_error_d"])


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
    assert innovation_whiteness(white) < TOL_IDENTIFY["white_noise_whiteness"]
    assert innovation_whiteness(coloured) == pytest.approx(0.225, abs=TOL_IDENTIFY["moving_average_whiteness"])


def test_cli_identify_on_a_sphere_log(tmp_path, capsys):
    from acouman.cli import main
    from acouman.experiments.runs import load_run_config, simulate

    simulate(load_run_config(None, objects=2, trajectory="infinity", duration=20.0, mode="gradient"), tmp_path)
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
    factor = TOL_IDENTIFY["kalman_q_factor"]
    assert q_true / factor <= res["q"] <= q_true * factor
    rest = variance_at_rest(rng.normal(0, 1e-3, (500, 2)) + 0.01)
    assert rest == pytest.approx(1e-6, rel=TOL_IDENTIFY["variance_at_rest"])


def test_cli_tune_kalman(tmp_path, capsys):
    from acouman.cli import main
    from acouman.experiments.runs import load_run_config, simulate

    simulate(load_run_config(None, objects=1, trajectory="hold", duration=8.0), tmp_path)
    code = main(["tune", "kalman", str(tmp_path / "log.npz"), "--rest", str(tmp_path / "log.npz"), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == 0 and len(d["W"]) == 2 and d["V"] > 0
    assert d["whiteness"] < TOL_IDENTIFY["tuned_whiteness"]  # measured 0.057 on this run


# ------------------------------------------------------------------ identification on the simulated rig
MODEL_ACTUATOR = {"actuator": "model"}


def _sphere_run(tmp_path, mode, duration=30.0, seed=0, **plant):
    from dataclasses import replace

    from acouman.experiments.runs import load_run_config, simulate

    cfg = load_run_config(None, objects=3, trajectory="infinity", duration=duration, mode=mode, seed=seed)
    cfg = replace(cfg, plant=replace(cfg.plant, **plant))
    return simulate(cfg, tmp_path)["log"]


@pytest.mark.parametrize("mode", ["gradient", "amplitude"])
def test_identification_recovers_the_simulated_plant(tmp_path, capsys, mode):
    """Closed loop on the simulated rig with the idealised actuator, whose parameters are known
    (drag 2.20 and the mode's g): the identified d and g within 5 % (measured: within 0.6 %)."""
    from acouman.cli import main

    log = _sphere_run(tmp_path, mode, **MODEL_ACTUATOR)
    assert main(["identify", log, "--model", f"sphere-{mode}", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    base = SPHERE_AMPLITUDE if mode == "amplitude" else SPHERE_GRADIENT
    assert d["plant"]["axis"] == {"d": 2.2, "g": base.g}
    assert all(abs(d["relative_error"]["axis"][key]) < PARAMETERS for key in ("d", "g"))
    assert d["d"] == pytest.approx(2.2, rel=PARAMETERS) and d["g"] == pytest.approx(base.g, rel=PARAMETERS)


@pytest.mark.slow
def test_triangle_identification_recovers_both_subsystems(tmp_path, capsys):
    """One triangle under LQR on reference steps, idealised actuator: d_t, g_t, d_r, g_r of the
    plant (the thesis's 5.36) within 5 % (measured: within 1.3 %)."""
    from acouman.cli import main
    from acouman.experiments.runs import simulate
    from acouman.experiments.tasks import TriangleRunConfig

    s = simulate(TriangleRunConfig(controller="lqr", trajectory="steps", duration=50.0, actuator="model"),
                           tmp_path)
    assert main(["identify", s["log"], "--model", "triangle", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert set(d["relative_error"]) == {"translation", "rotation"}
    for sub, m in (("translation", (0.814, 5.99e-6)), ("rotation", (1.16, 0.0243))):
        assert d["plant"][sub] == {"d": m[0], "g": m[1]}
        assert (d[sub]["d"], d[sub]["g"]) == pytest.approx(m, rel=PARAMETERS)
    # a sphere model on a triangle log is refused
    assert main(["identify", s["log"], "--model", "sphere-gradient"]) == 2
    assert "needs a gradient run" in capsys.readouterr().err


@pytest.mark.slow
def test_iterative_identification_converges_and_plots(tmp_path, capsys, saved_figures):
    """The procedure of 4.3.1 from a first guess half the plant's values: the final estimate
    within 5 % of the plant's, the estimates per iteration written and plotted (figure 4.4)."""
    from acouman.cli import main

    code = main(["identify", "--iterate", "--model", "sphere-gradient", "--actuator", "model", "--start-scale", "0.5",
                 "--iterations", "3", "--duration", "20", "--out", str(tmp_path), "--plot", "--json"])
    assert code == 0
    r = json.loads(capsys.readouterr().out)
    assert r["history"][0]["used"]["axis"]["d"] == pytest.approx(1.1)
    assert r["settled"] and 2 <= len(r["history"]) <= 3
    assert all(abs(r["relative_error"]["axis"][key]) < PARAMETERS for key in ("d", "g"))
    assert json.loads((tmp_path / "identification.json").read_text())["final"] == r["final"]
    # figure 4.4: per parameter, the estimates (first guess at iteration 0, then each
    # iteration's) as markers of the first colour where the JSON has them, joined by lines, and
    # the plant's value as a black dashed line
    from acouman.figures.runs import _COLORS

    fig = saved_figures.to(tmp_path / "identification.png")
    img = read_png(tmp_path / "identification.png")
    assert len(fig.axes) == 2  # d and g of the one axis model
    for ax, key in zip(fig.axes, ("d", "g")):
        its = [0] + [h["iteration"] for h in r["history"]]
        vals = [r["history"][0]["used"]["axis"][key]] + [h["identified"]["axis"][key] for h in r["history"]]
        ink = crop(colour_mask(img, _COLORS[0]), fig.box(ax), fig.legend_box(ax))
        markers = fig.to_pixels(ax, its, vals)
        assert near(ink, *markers, 1).all(), key
        radius = ax.lines[0].get_markersize() / 2 * fig.fig.dpi / 72  # px
        assert (distance_to_curve(ink.shape, *markers)[ink] <= radius + 1).mean() > 0.95, key
        x0, x1 = ax.get_xlim()
        plant = fig.to_pixels(ax, np.linspace(x0, x1, 50), np.full(50, r["plant"]["axis"][key]))
        black = crop(colour_mask(img, "#000000", 0.25), fig.box(ax), fig.legend_box(ax))
        assert near(black, *plant, 1).mean() > 0.4, key  # dashed


@pytest.mark.slow
def test_parameters_identified_on_the_field_rig_track_better(tmp_path):
    """On the simulated rig's field physics, the parameters the iterative procedure found
    (SIM_RIG_AMPLITUDE) track Infinity better than the thesis's, which were identified on
    another rig: the point of identifying."""
    from dataclasses import replace

    from acouman.experiments.runs import load_run_config, simulate
    from acouman.models import SIM_RIG_AMPLITUDE

    base = load_run_config(None, objects=3, trajectory="infinity", duration=30.0, mode="amplitude")
    thesis = simulate(replace(base, controller={"parameters": "thesis"}), tmp_path / "thesis")
    ident = simulate(replace(base, controller={"parameters": "simulated-rig"}), tmp_path / "ident")
    from acouman.runtime.log import load_log

    used = load_log(ident["log"])[1]["controller"]["model"]
    assert (used["d"], used["g"]) == (SIM_RIG_AMPLITUDE.d, SIM_RIG_AMPLITUDE.g)
    assert max(ident["rms_error_mm"]) < min(thesis["rms_error_mm"])


def test_bad_logs_are_refused(tmp_path, capsys):
    from acouman.cli import main

    np.savez(tmp_path / "empty.npz", x=np.zeros(3))
    assert main(["identify", str(tmp_path / "empty.npz"), "--model", "triangle"]) == 2
    assert "cannot read the log" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_bytes(b"not a log")
    assert main(["identify", str(tmp_path / "junk.npz"), "--model", "sphere-gradient"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot read the log" in err
    assert main(["identify", "--model", "sphere-gradient"]) == 2
    assert "give a run's LOG" in capsys.readouterr().err
    short = _sphere_run(tmp_path / "short", "gradient", duration=2.0)
    assert main(["identify", short, "--model", "sphere-gradient"]) == 2
    assert "too short" in capsys.readouterr().err
    # a run with every input zero (no excitation) is refused, not fitted
    a = dict(np.load(short))
    T = 400
    a.update(measured=np.random.default_rng(0).normal(0, 1e-3, (T, 3, 2)), u=np.zeros((T, 3, 2)), t=np.arange(T) * 0.04)
    np.savez(tmp_path / "flat.npz", **a)
    assert main(["identify", str(tmp_path / "flat.npz"), "--model", "sphere-gradient"]) == 2
    assert "no excitation" in capsys.readouterr().err


@pytest.mark.slow
def test_kalman_tuning_of_a_triangle_run_with_figure(tmp_path, capsys, saved_figures, monkeypatch):
    """Both triangle subsystems tuned, with the thesis's V by default, and the innovation
    autocovariance plotted (figure 5.5)."""
    from acouman.cli import main
    from acouman.experiments.runs import simulate
    from acouman.experiments.tasks import TriangleRunConfig
    from acouman.figures import runs as figures

    plotted = []
    draw = figures.plot_innovation_autocovariance
    monkeypatch.setattr(figures, "plot_innovation_autocovariance",
                        lambda curves, *args, **kw: (plotted.append(curves), draw(curves, *args, **kw)))
    s = simulate(TriangleRunConfig(controller="lqr", trajectory="orbit", duration=20.0), tmp_path)
    png = tmp_path / "innovations.png"
    assert main(["tune", "kalman", s["log"], "--plot", str(png), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    for sub in ("translation", "rotation"):
        W = np.array(d[sub]["W"])
        assert W.shape == (2, 2) and np.linalg.eigvalsh(W).min() > 0
        assert d[sub]["whiteness"] < TOL_IDENTIFY["tuned_whiteness"]
    assert d["rotation"]["V"] == pytest.approx(0.001) and d["translation"]["V"] == pytest.approx(0.873e-6)
    # figure 5.5: one panel per subsystem with the curves of the chosen q (the JSON's) and of
    # q / 100 and q * 100, each 1 at lag 0 and each in its colour where its values are; the
    # whiteness reported (a mean of per-series means of |autocovariance|) bounds the plotted
    # mean curve's
    curves, = plotted
    assert list(curves) == ["translation", "rotation"]
    fig = saved_figures.to(png)
    img = read_png(png)
    for ax, (sub, lines) in zip(fig.axes, curves.items()):
        q = d[sub]["q"]
        assert list(lines) == [f"q = {q:.3g} (chosen)", f"q = {q / 100:.3g}", f"q = {q * 100:.3g}"]
        chosen = lines[f"q = {q:.3g} (chosen)"]
        assert np.mean(np.abs(chosen[1:21])) <= d[sub]["whiteness"] * (1 + TOL_IDENTIFY["roundoff"])
        for m, c in enumerate(lines.values()):
            assert c[0] == pytest.approx(1.0)
            ink = crop(colour_mask(img, figures._COLORS[m]), fig.box(ax), fig.legend_box(ax))
            points = fig.to_pixels(ax, np.arange(len(c)), c)
            assert ink.sum() > 100 and (distance_to_curve(ink.shape, *points)[ink] <= 3).mean() > 0.95, (sub, m)
        assert near(ink, *points, 2).mean() > 0.9, sub  # the last curve drawn is on top everywhere


def test_parameter_set_and_actuator_are_validated_at_start(tmp_path, capsys):
    from acouman.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[controller]\nparameters = "my-rig"\n')
    assert main(["simulate", "spheres", "--config", str(bad), "--duration", "1", "--json"]) == 2
    err = capsys.readouterr().err
    assert "parameters must be one of thesis, simulated-rig" in err and err.count("\n") == 1
    bad.write_text('[plant]\nactuator = "ideal"\n')
    assert main(["simulate", "spheres", "--config", str(bad), "--duration", "1", "--json"]) == 2
    assert "actuator must be field or model" in capsys.readouterr().err
