"""Summaries of a run from its log alone, one per task, through the one log reader
(:func:`acouman.runtime.log.load_log`).

Where the log has the true poses (the simulated rig) the tracking figures compare them with
the reference; on a real rig they compare the measured poses, and ``error_source`` says which.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..array import AMPLITUDE_CAP, TransducerArray
from ..control.assembly import _wrap_period, symmetry_period
from ..control.triangles import Triangle
from ..field import propagators
from ..geometry import separation
from ..runtime.log import load_log

__all__ = ["summarise", "summarise_spheres", "summarise_triangles", "summarise_assembly", "achieved_amplitudes",
           "at_goals", "max_overlap", "max_overlap_over_time"]


def _tracked(a: dict[str, np.ndarray]) -> tuple[np.ndarray, str]:
    """The poses to judge tracking by: the true ones where known, else the measured ones."""
    true = a["true"]
    if true.size and np.isfinite(true).any():
        return true, "true"
    return a["measured"], "measured"


def achieved_amplitudes(arrays: dict[str, np.ndarray], array: TransducerArray) -> np.ndarray:
    """|P| that the logged phases and duties make at the logged commanded points (T, K); NaN where none.

    The transducers' complex amplitudes are made period by period (4 kB for 256), not for the
    whole log at once (4 kB a period, 1.3 GB for a 90,000-period hour with its temporaries).
    """
    pts = arrays["points"]
    T, K, _ = pts.shape
    out = np.full((T, K), np.nan)
    phases, duties = arrays["phases"], arrays["duties"]
    for k in range(T):
        ok = np.all(np.isfinite(pts[k]), axis=1)
        if ok.any():
            u = np.exp(1j * phases[k]) * (duties[k] > 0)
            out[k, ok] = np.abs(propagators(array, pts[k, ok]).m @ u)
    return out


def _rms(err: np.ndarray, late: np.ndarray, i: int) -> float | None:
    e = err[late, i]
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e**2))) if e.size else None


def _max(err: np.ndarray, late: np.ndarray, i: int) -> float | None:
    e = err[late, i]
    e = e[np.isfinite(e)]
    return float(np.max(e)) if e.size else None


def summarise_spheres(log_path: str | Path, array: TransducerArray | None = None, settle: float = 5.0) -> dict[str, Any]:
    """Tracking and safety figures of a sphere run."""
    arrays, config = load_log(log_path)
    array = array or TransducerArray.acouman16()
    t = arrays["t"]
    late = t >= settle
    pos, source = _tracked(arrays)
    err = np.linalg.norm(pos - arrays["reference"], axis=2) * 1e3  # (T, K) mm
    K = pos.shape[1]
    dmin = np.inf
    for i in range(K):
        for j in range(i + 1, K):
            d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
            if np.isfinite(d).any():
                dmin = min(dmin, float(np.nanmin(d)))
    cmd = arrays["amplitudes"]
    res: dict[str, Any] = {
        "task": "spheres", "mode": config["run"]["mode"], "trajectory": config["trajectory"], "objects": K,
        "periods": int(arrays["periods"]), "complete": bool(arrays["complete"]), "error_source": source,
        "rms_error_mm": [_rms(err, late, i) for i in range(K)],
        "max_error_mm": [_max(err, late, i) for i in range(K)],
        "min_distance_mm": float(dmin * 1e3) if np.isfinite(dmin) else None,
        "solve_failures": int(np.sum(~arrays["solve_ok"])),
        "missed_detections": int(np.sum(~np.isfinite(arrays["measured"][:, :, 0]))),
    }
    if np.isfinite(cmd).any():
        got = achieved_amplitudes(arrays, array)
        rel = np.abs(got / cmd - 1)
        commanded = np.isfinite(cmd).any(axis=1)
        ok = np.all((rel <= 0.05) | ~np.isfinite(cmd), axis=1)
        res["max_commanded_amplitude_pa"] = float(np.nanmax(cmd))
        res["amplitude_cap_pa"] = AMPLITUDE_CAP
        res["field_match_fraction"] = float(ok[commanded].mean()) if commanded.any() else float("nan")
        res["max_achieved_amplitude_pa"] = float(np.nanmax(got))
    else:
        res["max_commanded_amplitude_pa"] = None
    return res


def summarise_triangles(log_path: str | Path, settle: float = 5.0) -> dict[str, Any]:
    """Position and orientation tracking of a triangle run."""
    a, config = load_log(log_path)
    t = a["t"]
    late = t >= settle
    q, source = _tracked(a)
    pe = np.linalg.norm(q[:, :, :2] - a["reference"][:, :, :2], axis=2) * 1e3
    oe = np.degrees(np.abs((q[:, :, 2] - a["reference"][:, :, 2] + np.pi) % (2 * np.pi) - np.pi))
    K = pe.shape[1]
    return {
        "task": "triangles", "controller": config["run"]["controller"], "objects": K, "periods": int(a["periods"]),
        "complete": bool(a["complete"]), "trajectory": config["trajectory"], "error_source": source,
        "parameters": config["run"].get("parameters"), "qr_scale": config["run"].get("qr_scale"),
        "mpc_backend": config["controller"]["mpc"]["backend"] if config["run"]["controller"] == "mpc" else None,
        "geometry_backend": config["controller"].get("geometry_backend"),
        "rms_position_mm": [_rms(pe, late, i) for i in range(K)],
        "rms_orientation_deg": [_rms(oe, late, i) for i in range(K)],
        "max_commanded_amplitude_pa": float(np.nanmax(a["amplitudes"])) if np.isfinite(a["amplitudes"]).any() else None,
    }


def at_goals(goals: np.ndarray, q: np.ndarray, position_tolerance: float, orientation_tolerance: float,
             period: float = 2 * math.pi) -> np.ndarray:
    """Which objects (poses ``q`` (..., n, 3): any leading axes, such as the periods of a log)
    are within the tolerances of their ``goals`` (n, 3); orientations compare modulo
    ``period`` (the triangle's rotational symmetry,
    :func:`~acouman.control.assembly.symmetry_period`)."""
    pe = np.linalg.norm(q[..., :2] - goals[:, :2], axis=-1)
    oe = np.abs(_wrap_period(q[..., 2] - goals[:, 2], period))
    return (pe <= position_tolerance) & (oe <= orientation_tolerance)


def max_overlap_over_time(triangle: Triangle, poses: np.ndarray) -> float:
    """The deepest overlap of two triangles at poses ``poses`` (T, n, 3) over all T periods, m
    (0 when none overlap): :func:`max_overlap` of every period at once, the same separations
    elementwise (:func:`~acouman.geometry.separation`'s arithmetic)."""
    q = np.asarray(poses, float)
    T, n = q.shape[0], q.shape[1] if q.ndim == 3 else 0
    if T == 0 or n < 2:
        return 0.0
    fin = np.isfinite(q).all(axis=2)  # (T, n)
    V, N = triangle.outlines_many(np.where(fin[..., None], q, 0.0).reshape(-1, 3))
    V, N = V.reshape(T, n, 3, 2), N.reshape(T, n, 3, 2)
    worst = 0.0
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = q[:, i, 0] - q[:, j, 0], q[:, i, 1] - q[:, j, 1]
            with np.errstate(invalid="ignore"):
                near = fin[:, i] & fin[:, j] & (np.sqrt(dx * dx + dy * dy) < 0.05)
            if not near.any():
                continue
            sep = np.full(int(near.sum()), -np.inf)
            for a, b in ((i, j), (j, i)):
                Va, Na, Vb = V[near, a], N[near, a], V[near, b]  # (t, 3, 2)
                for k in range(3):  # each edge of a against every vertex of b
                    t = ((Vb[:, :, 0] - Va[:, k, None, 0]) * Na[:, k, None, 0]
                         + (Vb[:, :, 1] - Va[:, k, None, 1]) * Na[:, k, None, 1])
                    sep = np.maximum(sep, t.min(axis=1))
            worst = max(worst, float(-sep.min()))
    return worst


def max_overlap(triangle: Triangle, q: np.ndarray) -> float:
    """The deepest overlap of two triangles at poses ``q`` (n, 3), m (0 when none overlap)."""
    worst = 0.0
    n = q.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            if np.isfinite(q[[i, j]]).all() and np.linalg.norm(q[i, :2] - q[j, :2]) < 0.05:
                worst = max(worst, -separation(triangle.world_vertices(*q[i]), triangle.world_vertices(*q[j])))
    return worst


def summarise_assembly(log_path: str | Path, position_tolerance: float | None = None,
                       orientation_tolerance: float | None = None) -> dict[str, Any]:
    """Final pose errors, whether and when the formation was assembled (every triangle within
    the tolerances from then to the end), the order used, the worst overlap. The tolerances
    default to the run's."""
    a, config = load_log(log_path)
    run = config["run"]
    position_tolerance = run["position_tolerance"] if position_tolerance is None else position_tolerance
    orientation_tolerance = run["orientation_tolerance"] if orientation_tolerance is None else orientation_tolerance
    fd = config["formation"]
    t = a["t"]
    slot = a["slot"][-1] if len(t) else np.full(len(fd["names"]), -1)
    assigned = bool(np.all(slot >= 0))
    obj = np.argsort(slot) if assigned else np.arange(len(slot))  # the object at each goal
    poses, source = _tracked(a)
    q = poses[:, obj]  # by goal
    goals = np.asarray(a["goals"])
    pe = np.linalg.norm(q[:, :, :2] - goals[None, :, :2], axis=2)
    tri = Triangle(fd["triangle"]["base"], fd["triangle"]["height"])
    # an equilateral triangle turned by 120 degrees about its centroid is the same outline
    oe = np.abs(_wrap_period(q[:, :, 2] - goals[None, :, 2], symmetry_period(tri)))
    ok = ((pe <= position_tolerance) & (oe <= orientation_tolerance)).all(axis=1) & np.all(a["slot"] >= 0, axis=1)
    assembled = bool(ok[-1]) if len(ok) else False
    time_s = None
    if assembled:
        bad = np.flatnonzero(~ok)
        first = bad[-1] + 1 if len(bad) else 0
        time_s = float(t[first])
    overlap = max_overlap_over_time(tri, poses)
    return {
        "task": "assembly", "formation": fd["name"], "objects": len(fd["names"]), "names": fd["names"],
        "order": fd["order"], "controller": run["controller"], "seed": run["seed"], "error_source": source,
        "geometry_backend": config["controller"].get("geometry_backend"),
        "periods": int(a["periods"]), "complete": bool(a["complete"]),
        "assembled": assembled, "time_s": time_s,
        "assignment": {fd["names"][g]: int(obj[g]) for g in range(len(obj))} if assigned else None,
        "pose_errors_mm": [float(v) * 1e3 for v in pe[-1]] if len(pe) else [],
        "orientation_errors_deg": [float(np.degrees(v)) for v in oe[-1]] if len(oe) else [],
        "tolerances": {"position_mm": position_tolerance * 1e3, "orientation_deg": math.degrees(orientation_tolerance)},
        "max_overlap_mm": overlap * 1e3,
        "max_commanded_amplitude_pa": float(np.nanmax(a["amplitudes"])) if np.isfinite(a["amplitudes"]).any()
        else None,
        # periods sent with every output off (PlannerConfig.release_position), from the logged duties
        "outputs_off_periods": int((np.asarray(a["duties"]) == 0).all(axis=1).sum()) if len(t) else 0,
    }


def summarise(log_path: str | Path, array: TransducerArray | None = None) -> dict[str, Any]:
    """The summary of any task's log (the task is read from the log)."""
    config = load_log(log_path)[1]  # the arrays let go at once: the task's summary reads them again
    task = config.get("task")
    if task == "spheres":
        return summarise_spheres(log_path, array)
    if task == "triangles":
        return summarise_triangles(log_path)
    if task == "assembly":
        return summarise_assembly(log_path)
    from ..errors import InputError

    raise InputError(f"{log_path}: the log names no known task ({task!r})")
