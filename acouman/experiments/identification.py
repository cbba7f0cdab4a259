"""Identification of a run's log and the iterative procedure of thesis 4.3.1 and 5.3.1.

:func:`identify_log` estimates the model parameters from one closed-loop run.
:func:`iterate_identification` automates the thesis's loop against the simulated rig: run the
closed loop with the current estimates (the LQR gain, its R by the no-saturation rule, and
the Kalman predictor are redesigned from them), identify from the run, and repeat until the
estimates settle.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..control.identify import (
    AxisFit,
    IdentificationError,
    identify_axis,
    sphere_data_from_log,
    subsystem_series,
    triangle_data_from_log,
    tune_kalman,
    variance_at_rest,
)
from ..models import SPHERE_AMPLITUDE, SPHERE_GRADIENT, AxisModel
from ..runtime.log import json_text, load_log

__all__ = ["MODELS", "identify_log", "iterate_identification", "known_parameters", "tune_kalman_log"]

#: identification targets: name -> the subsystems and the thesis's parameters of each
MODELS = ("sphere-amplitude", "sphere-gradient", "triangle")


def _thesis(model: str) -> dict[str, AxisModel]:
    from ..problems.mpc import TRIANGLE_ROTATION, TRIANGLE_TRANSLATION

    if model == "sphere-amplitude":
        return {"axis": SPHERE_AMPLITUDE}
    if model == "sphere-gradient":
        return {"axis": SPHERE_GRADIENT}
    if model == "triangle":
        return {"translation": TRIANGLE_TRANSLATION, "rotation": TRIANGLE_ROTATION}
    raise IdentificationError(f"unknown model {model!r}; use one of {', '.join(MODELS)}")


def _read(log: str | Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    try:
        return load_log(log)
    except (OSError, ValueError, KeyError) as exc:
        raise IdentificationError(f"cannot read the log {log}: {exc}") from None


def known_parameters(config: dict[str, Any], model: str) -> dict[str, dict[str, float]] | None:
    """The plant's true parameters where a simulated run's log states them (the idealised
    ``model`` actuator); ``None`` otherwise."""
    plant = config.get("plant", {})
    if plant.get("actuator") != "model":
        return None
    if model == "triangle":
        gt, gr = plant["model_gains"]
        return {"translation": {"d": plant["drag"], "g": gt}, "rotation": {"d": plant["rotational_drag"], "g": gr}}
    return {"axis": {"d": plant["drag"], "g": plant["model_gain"]}}


def identify_log(log: str | Path, model: str, method: str = "pem") -> dict[str, Any]:
    """Identify ``model``'s parameters from one run's log.

    Returns a dict with, per subsystem (``axis`` for a sphere model, ``translation`` and
    ``rotation`` for the triangle), ``d``, ``g``, ``fit_percent`` and the fit details (also at
    the top level for a sphere model), the thesis's values, and the plant's
    true values when the log states them.

    Raises
    ------
    IdentificationError
        For an unreadable log, a log of the wrong kind, or data that do not identify the model.
    """
    thesis = _thesis(model)
    arrays, cfg = _read(log)
    delay = int(cfg.get("controller", {}).get("delay", 2))
    run = cfg.get("run", {})
    if model == "triangle":
        if "controller" not in run or "mode" in run:
            raise IdentificationError(f"the log {log} is not of a triangle run; --model triangle needs one")
        data = triangle_data_from_log(arrays, delay)
    else:
        mode = run.get("mode")
        want = "amplitude" if model == "sphere-amplitude" else "gradient"
        if mode != want:
            what = f"a {mode} run" if mode else "not of a sphere run"
            raise IdentificationError(f"the log is {what}; --model {model} needs a {want} run")
        data = {"axis": sphere_data_from_log(arrays, delay)}
    out: dict[str, Any] = {"model": model}
    for name, base in thesis.items():
        y, u = data[name]
        fit: AxisFit = identify_axis(y, u, d0=base.d, g0=base.g, method=method)
        out[name] = fit.as_dict()
    if model != "triangle":
        out.update(out["axis"])
    out["thesis"] = {name: {"d": m.d, "g": m.g} for name, m in thesis.items()}
    known = known_parameters(cfg, model)
    if known is not None:
        out["plant"] = known
        out["relative_error"] = {name: {k: out[name][k] / known[name][k] - 1.0 for k in ("d", "g")} for name in known}
    return out


def tune_kalman_log(log: str | Path, rest: str | Path | None = None) -> tuple[dict[str, Any], dict]:
    """Kalman tuning (4.3.2) of a sphere or triangle run's log, per subsystem.

    V is the variance measured in the log ``rest`` of the same objects at rest, or the
    thesis's (1.17 mm^2 for balls; 0.873 mm^2 and 0.001 rad^2 for triangles); W is chosen by
    innovation whiteness for the models the run's controller used.

    Returns
    -------
    result : dict
        Per subsystem ``W``, ``V``, ``whiteness``, ``q`` (also at the top level for balls).
    curves : dict
        Per subsystem, the normalised innovation autocovariance of the chosen q and its
        neighbours (figures 4.5, 5.5).
    """
    from ..control.planar import TRIANGLE_V_ROTATION, TRIANGLE_V_TRANSLATION
    from ..problems.mpc import TRIANGLE_ROTATION, TRIANGLE_TRANSLATION

    def model_of(d: dict | None, base: AxisModel) -> AxisModel:
        return base.with_params(d.get("d"), d.get("g")) if isinstance(d, dict) else base

    a, cfg = _read(log)
    for key in ("measured", "u"):
        if key not in a:
            raise IdentificationError(f"the log has no {key!r} array; it is not a run log")
    meas = np.asarray(a["measured"], float)
    if meas.ndim != 3 or len(meas) < 100:
        raise IdentificationError(f"tuning needs at least 100 periods of measurements, the log {log} has "
                                  f"{len(meas) if meas.ndim else 0}")
    ctrl = cfg.get("controller", {})
    delay = int(ctrl.get("delay", 2))
    ys, us = subsystem_series(meas), subsystem_series(a["u"], angles=False)
    if "axis" in ys:
        base = SPHERE_AMPLITUDE if cfg.get("run", {}).get("mode") == "amplitude" else SPHERE_GRADIENT
        models, V = {"axis": model_of(ctrl.get("model"), base)}, {"axis": 1.17e-6}
    else:
        models = {"translation": model_of(ctrl.get("translation"), TRIANGLE_TRANSLATION),
                  "rotation": model_of(ctrl.get("rotation"), TRIANGLE_ROTATION)}
        V = {"translation": TRIANGLE_V_TRANSLATION, "rotation": TRIANGLE_V_ROTATION}
    if rest is not None:
        r, _ = _read(rest)
        if "measured" not in r or np.asarray(r["measured"]).shape[1:] != meas.shape[1:]:
            raise IdentificationError(f"the log at rest {rest} does not hold the same objects as {log}")
        at_rest = np.asarray(r["measured"], float)
        if len(at_rest) < 30 or not np.isfinite(at_rest[10:]).any():
            raise IdentificationError(f"the log at rest {rest} needs at least 30 periods with measurements, "
                                      f"got {len(at_rest)}")
        V = {name: variance_at_rest(y) for name, y in subsystem_series(at_rest[10:]).items()}
    out: dict[str, Any] = {}
    curves = {}
    for name, model in models.items():
        res = tune_kalman(ys[name], us[name], model, V[name], delay=delay)
        out[name] = {k: res[k] for k in ("W", "V", "whiteness", "q")}
        curves[name] = {k: np.array(v) for k, v in res["curves"].items()}
    if "axis" in out:
        out.update(out["axis"])
    return out, curves


def _run(model: str, params: dict[str, tuple[float, float]], duration: float, actuator: str, seed: int,
         out_dir: Path) -> dict[str, Any]:
    """One closed-loop experiment on the simulated rig with controllers designed for ``params``."""
    if model == "triangle":
        from .runs import simulate
        from .tasks import TriangleRunConfig

        cfg = TriangleRunConfig(controller="lqr", trajectory="steps", duration=duration, seed=seed,
                                actuator=actuator, translation=params["translation"], rotation=params["rotation"])
        s = simulate(cfg, out_dir)
        return {"log": s["log"], "rms_position_mm": s["rms_position_mm"], "rms_orientation_deg": s["rms_orientation_deg"]}
    from dataclasses import replace

    from .runs import load_run_config, simulate

    mode = "amplitude" if model == "sphere-amplitude" else "gradient"
    cfg = load_run_config(None, objects=3, trajectory="infinity", mode=mode, duration=duration, seed=seed)
    d, g = params["axis"]
    cfg = replace(cfg, plant=replace(cfg.plant, actuator=actuator), controller=replace(cfg.controller, d=d, g=g))
    s = simulate(cfg, out_dir)
    return {"log": s["log"], "rms_error_mm": s["rms_error_mm"]}


def iterate_identification(model: str, out_dir: str | Path, iterations: int = 5, duration: float = 60.0,
                           actuator: str = "field", start_scale: float = 1.0, tolerance: float = 0.02, seed: int = 0,
                           method: str = "pem", progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The iterative closed-loop identification of 4.3.1 against the simulated rig.

    Starts from the thesis's parameters times ``start_scale`` (both d and g), then repeats: a
    ``duration``-second closed-loop run with the controller and predictor designed from the
    current estimates (spheres: 3 balls on Infinity; triangle: one triangle under LQR on
    random reference steps, which excite its transients), identification from that run's log,
    and the estimates replaced by the identified ones. Stops after ``iterations`` runs or when
    no parameter changed by more than ``tolerance`` (relative).

    Returns
    -------
    dict
        ``history``: per iteration the parameters used, those identified and the run's
        tracking error; ``final``: the mean of the estimates from the runs designed from
        identified parameters (every run after the first; the thesis also takes the mean of
        its experiments); ``last``: the last estimates; ``settled`` (bool); ``plant``: the
        true parameters when the actuator is the idealised ``model`` one.
    """
    if iterations < 1:
        raise IdentificationError("at least one iteration is needed")
    if not (np.isfinite(start_scale) and start_scale > 0):
        raise IdentificationError("start_scale must be positive")
    if not duration >= 10.0:
        raise IdentificationError("each identification run needs at least 10 s")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    thesis = _thesis(model)
    params = {name: (m.d * start_scale, m.g * start_scale) for name, m in thesis.items()}
    history = []
    settled = False
    plant = None
    for it in range(iterations):
        run = _run(model, params, duration, actuator, seed + it, out / f"iteration-{it + 1}")
        res = identify_log(run["log"], model, method)
        plant = res.get("plant")
        new = {name: (res[name]["d"], res[name]["g"]) for name in thesis}
        change = max(abs(new[n][i] / params[n][i] - 1.0) for n in thesis for i in (0, 1))
        history.append({"iteration": it + 1, "used": {n: {"d": p[0], "g": p[1]} for n, p in params.items()},
                        "identified": {n: {"d": p[0], "g": p[1], "fit_percent": res[n]["fit_percent"]}
                                       for n, p in new.items()},
                        "change": change, **{k: v for k, v in run.items() if k != "log"}, "log": run["log"]})
        if progress is not None:
            progress(f"iteration {it + 1}: " + ", ".join(f"{n} d = {p[0]:.4g}, g = {p[1]:.4g}" for n, p in new.items())
                     + f" (largest change {100 * change:.1f} %)")
        params = new
        if change <= tolerance:
            settled = True
            break
    # The thesis takes the mean of its experiments; the first run here is designed from the
    # first guess, so the mean is over the runs designed from identified parameters.
    used = history[1:] if len(history) > 1 else history
    final = {n: {k: float(np.mean([h["identified"][n][k] for h in used])) for k in ("d", "g")} for n in thesis}
    result = {"model": model, "actuator": actuator, "duration_s": duration, "start_scale": start_scale,
              "tolerance": tolerance, "history": history, "settled": settled, "final": final,
              "last": {n: {"d": p[0], "g": p[1]} for n, p in params.items()},
              "thesis": {n: {"d": m.d, "g": m.g} for n, m in thesis.items()}}
    if plant is not None:
        result["plant"] = plant
        result["relative_error"] = {n: {k: result["final"][n][k] / plant[n][k] - 1.0 for k in ("d", "g")}
                                    for n in plant}
    (out / "identification.json").write_text(json_text(result, indent=1))
    return result
