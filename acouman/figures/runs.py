"""Figures of sphere runs: tracking in the style of thesis figure 4.7, the amplitude-against-
gradient comparison (4.7a-b), and an animation of balls and field."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..array import TransducerArray
from ..field import propagators
from ..runtime.log import load_log

__all__ = ["plot_tracking", "plot_comparison", "animate_run", "plot_triangle_comparison", "plot_assembly", "animate_assembly",
           "plot_identification", "plot_innovation_autocovariance", "plot_assembly_offsets", "formation_offsets"]

_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_tracking(log_path: str | Path, out: str | Path, title: str = "") -> None:
    """Reference (dashed) and true position (solid) in the plane and over time, per ball."""
    plt = _plt()
    a, cfg = load_log(log_path)
    t, ref, tru = a["t"], a["reference"] * 1e3, a["true"] * 1e3
    K = ref.shape[1]
    fig = plt.figure(figsize=(11, 5.2), dpi=110)
    ax0 = fig.add_subplot(1, 2, 1)
    for i in range(K):
        c = _COLORS[i % len(_COLORS)]
        ax0.plot(ref[:, i, 0], ref[:, i, 1], "--", color=c, lw=1)
        ax0.plot(tru[:, i, 0], tru[:, i, 1], "-", color=c, lw=1.2, label=f"ball {i + 1}")
    ax0.set_aspect("equal")
    ax0.set_xlabel("x (mm)")
    ax0.set_ylabel("y (mm)")
    ax0.legend(fontsize=8)
    ax0.set_title("plane: reference dashed, ball solid")
    for j, lab in enumerate(("x", "y")):
        ax = fig.add_subplot(2, 2, 2 + 2 * j)
        for i in range(K):
            c = _COLORS[i % len(_COLORS)]
            ax.plot(t, ref[:, i, j], "--", color=c, lw=1)
            ax.plot(t, tru[:, i, j], "-", color=c, lw=1.1)
        ax.set_ylabel(f"{lab} (mm)")
        ax.grid(alpha=0.3)
    ax.set_xlabel("t (s)")
    run = cfg.get("run", {})
    fig.suptitle(title or f"{run.get('mode', '')} control, {cfg.get('trajectory', {}).get('name', '')}, "
                 f"{K} ball(s)")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_comparison(logs: dict[str, str | Path], out: str | Path, settle: float = 5.0) -> None:
    """Thesis figure 4.7a-b: distance from the reference over time for each mode, and paths."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), dpi=110)
    for m, (label, path) in enumerate(logs.items()):
        a, _ = load_log(path)
        err = np.linalg.norm(a["true"] - a["reference"], axis=2) * 1e3
        rms = np.sqrt(np.mean(err[a["t"] >= settle] ** 2))
        axes[0].plot(a["t"], err.mean(axis=1), label=f"{label} (RMS {rms:.2f} mm)", lw=1.1)
        tru, ref = a["true"] * 1e3, a["reference"] * 1e3
        for i in range(tru.shape[1]):
            axes[1].plot(tru[:, i, 0], tru[:, i, 1], lw=0.9, color=_COLORS[m], alpha=0.8,
                         label=label if i == 0 else None)
        if m == 0:
            for i in range(ref.shape[1]):
                axes[1].plot(ref[:, i, 0], ref[:, i, 1], "k--", lw=0.8, label="reference" if i == 0 else None)
    axes[0].set_xlabel("t (s)")
    axes[0].set_ylabel("mean distance from reference (mm)")
    axes[0].grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[1].set_aspect("equal")
    axes[1].set_xlabel("x (mm)")
    axes[1].set_ylabel("y (mm)")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _field_canvas(plt, array: TransducerArray, z: float, grid: int, half_width: float, cmap: str):
    """The propagators of a grid x grid square of the object plane (once), and a figure with
    an |P| image over it (mm axes, 0-2500 Pa) and its colour bar."""
    xs = np.linspace(-half_width, half_width, grid)
    X, Y = np.meshgrid(xs, xs)
    M = propagators(array, np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])).m  # (G, N)
    fig, ax = plt.subplots(figsize=(5.6, 4.8), dpi=75)
    e = half_width * 1e3
    im = ax.imshow(np.zeros((grid, grid)), origin="lower", cmap=cmap, vmin=0, vmax=2500, extent=[-e, e, -e, e])
    fig.colorbar(im, ax=ax, label="|P| (Pa)", fraction=0.046)
    return M, fig, ax, im


def animate_run(log_path: str | Path, out: str | Path, array: TransducerArray | None = None,
                every: int = 10, fps: int = 10, grid: int = 96, half_width: float = 0.06) -> int:
    """A GIF of |P| in the object plane with the balls, their references and high-pressure points.

    One frame every ``every`` periods; returns the number of frames.
    """
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    a, cfg = load_log(log_path)
    array = array or TransducerArray.acouman16()
    z = float(cfg.get("plant", {}).get("z", 0.075))
    radius = float(cfg.get("plant", {}).get("radius", 0.005))
    M, fig, ax, im = _field_canvas(plt, array, z, grid, half_width, "viridis")
    frames = list(range(0, len(a["t"]), every))
    mm = 1e3
    K = a["true"].shape[1]
    balls = [plt.Circle((0, 0), radius * mm, fill=False, color="white", lw=1.5) for _ in range(K)]
    for b in balls:
        ax.add_patch(b)
    refs, = ax.plot([], [], "x", color="#ff4136", ms=7, mew=2)
    hp, = ax.plot([], [], ".", color="#ffdc00", ms=6)
    label = ax.text(0.02, 0.96, "", transform=ax.transAxes, color="white", va="top", fontsize=9)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    fig.tight_layout()

    def draw(k: int):
        amp = np.abs(M @ np.exp(1j * a["phases"][k])).reshape(grid, grid)
        im.set_data(amp)
        for i, b in enumerate(balls):
            b.center = (a["true"][k, i, 0] * mm, a["true"][k, i, 1] * mm)
        refs.set_data(a["reference"][k, :, 0] * mm, a["reference"][k, :, 1] * mm)
        p = a["points"][k]
        ok = np.isfinite(p[:, 0])
        hp.set_data(p[ok, 0] * mm, p[ok, 1] * mm)
        label.set_text(f"t = {a['t'][k]:5.1f} s")
        return [im, refs, hp, label, *balls]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(str(out), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return len(frames)


def plot_triangle_comparison(logs: dict[str, str | Path], out: str | Path, settle: float = 5.0) -> None:
    """Thesis figure 5.6: x, y and orientation against time for each controller, with the
    reference, and the paths in the plane."""
    plt = _plt()
    fig = plt.figure(figsize=(12, 6.5), dpi=110)
    axes = [fig.add_subplot(3, 2, 2 * i + 1) for i in range(3)]
    plane = fig.add_subplot(1, 2, 2)
    ref_done = False
    for m, (label, path) in enumerate(logs.items()):
        a, _ = load_log(path)
        t, tru, ref = a["t"], a["true"][:, 0], a["reference"][:, 0]
        late = t >= settle
        pe = np.sqrt(np.mean(np.linalg.norm(tru[late, :2] - ref[late, :2], axis=1) ** 2)) * 1e3
        oe = np.degrees(np.sqrt(np.mean(((tru[late, 2] - ref[late, 2] + np.pi) % (2 * np.pi) - np.pi) ** 2)))
        c = _COLORS[m]
        lab = f"{label} (RMS {pe:.1f} mm, {oe:.1f} deg)"
        axes[0].plot(t, tru[:, 0] * 1e3, color=c, lw=1, label=lab)
        axes[1].plot(t, tru[:, 1] * 1e3, color=c, lw=1)
        axes[2].plot(t, np.degrees(np.unwrap(tru[:, 2])), color=c, lw=1)
        plane.plot(tru[:, 0] * 1e3, tru[:, 1] * 1e3, color=c, lw=1, label=label)
        if not ref_done:
            axes[0].plot(t, ref[:, 0] * 1e3, "k--", lw=0.8, label="reference")
            axes[1].plot(t, ref[:, 1] * 1e3, "k--", lw=0.8)
            axes[2].plot(t, np.degrees(ref[:, 2]), "k--", lw=0.8)
            plane.plot(ref[:, 0] * 1e3, ref[:, 1] * 1e3, "k--", lw=0.8, label="reference")
            ref_done = True
    for ax, lab in zip(axes, ("x (mm)", "y (mm)", "orientation (deg)")):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[2].set_xlabel("t (s)")
    plane.set_aspect("equal")
    plane.set_xlabel("x (mm)")
    plane.set_ylabel("y (mm)")
    plane.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _triangle_outline(vertices: np.ndarray, x: float, y: float, th: float) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    V = vertices @ np.array([[c, s], [-s, c]]) + [x, y]
    return np.vstack([V, V[:1]])


def plot_assembly(log_path: str | Path, out: str | Path, snapshots: int = 5) -> None:
    """Thesis figure 6.2 and 6.3: x, y and orientation of every triangle against time (true
    pose solid, goal as a full horizontal line, measured dashed) with the moments the
    supervisor switched each object to its goal, and snapshots of the pool."""
    plt = _plt()
    a, cfg = load_log(log_path)
    fd = cfg["formation"]
    names = fd["names"]
    tri = np.array(_tri_vertices(fd["triangle"]))
    slot = a["slot"][-1]
    obj = np.argsort(slot) if np.all(slot >= 0) else np.arange(len(slot))  # the object at each goal
    t, goals = a["t"], np.asarray(a["goals"])
    q, meas, points, stage = a["true"][:, obj], a["measured"][:, obj], a["points"][:, obj], a["stage"][:, obj]
    K = q.shape[1]
    fig = plt.figure(figsize=(13, 9), dpi=100)
    axes = [fig.add_subplot(4, 1, i + 1) for i in range(3)]
    for i in range(K):
        c = _COLORS[i % len(_COLORS)]
        th = np.degrees(np.unwrap(q[:, i, 2]))
        g0 = np.degrees(goals[i, 2])
        gth = np.full_like(t, g0 + 360 * np.round((th[-1] - g0) / 360))
        mth = np.degrees(meas[:, i, 2])
        mth = mth + 360 * np.round((th - mth) / 360)
        for ax, val, m, g in ((axes[0], q[:, i, 0] * 1e3, meas[:, i, 0] * 1e3, np.full_like(t, goals[i, 0] * 1e3)),
                              (axes[1], q[:, i, 1] * 1e3, meas[:, i, 1] * 1e3, np.full_like(t, goals[i, 1] * 1e3)),
                              (axes[2], th, mth, gth)):
            ax.plot(t, g, "-", color=c, lw=2.2, alpha=0.35)
            ax.plot(t, m, "--", color=c, lw=0.7)
            ax.plot(t, val, "-", color=c, lw=1.0, label=names[i] if ax is axes[0] else None)
        sw = np.flatnonzero(np.diff(stage[:, i]) > 0)
        for k in sw:
            for ax in axes:
                ax.axvline(t[k + 1], color=c, lw=0.8, ls=":")
    for ax, lab in zip(axes, ("x (mm)", "y (mm)", "orientation (deg)")):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=K)
    axes[0].set_title("goal (thick), measured (dashed), true (solid); dotted: switched to goal", fontsize=9)
    axes[2].set_xlabel("t (s)")
    idx = np.linspace(0, len(t) - 1, snapshots).astype(int)
    for s, k in enumerate(idx):
        ax = fig.add_subplot(4, snapshots, 3 * snapshots + s + 1)
        for i in range(K):
            c = _COLORS[i % len(_COLORS)]
            G = _triangle_outline(tri, *goals[i]) * 1e3
            ax.fill(G[:, 0], G[:, 1], color=c, alpha=0.15)
            P = _triangle_outline(tri, *q[k, i]) * 1e3
            ax.plot(P[:, 0], P[:, 1], "-", color=c, lw=1.2)
            p = points[k, i]
            if np.isfinite(p[0]):
                ax.plot(p[0] * 1e3, p[1] * 1e3, ".", color=c, ms=5)
        ax.set_xlim(-62, 62)
        ax.set_ylim(-62, 62)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        ax.set_title(f"t = {t[k]:.1f} s", fontsize=8)
    fig.suptitle(f"assembly of {fd['name']} ({cfg['run']['controller']}, seed {cfg['run']['seed']}); "
                 f"order {', '.join(fd['order'])}")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _tri_vertices(d: dict) -> np.ndarray:
    from ..control.triangles import Triangle

    return Triangle(float(d["base"]), float(d["height"])).vertices


def animate_assembly(log_path: str | Path, out: str | Path, array: TransducerArray | None = None,
                     every: int = 10, fps: int = 10, grid: int = 80, half_width: float = 0.065) -> int:
    """A GIF of |P| in the object plane with the triangles, their goals (shaded) and foci (the
    MPC's as dots, the second foci for torque, where the log has them, as rings)."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter

    a, cfg = load_log(log_path)
    array = array or TransducerArray.acouman16()
    z = float(cfg.get("plant", {}).get("z", 0.075))
    tri = _tri_vertices(cfg["formation"]["triangle"])
    M, fig, ax, im = _field_canvas(plt, array, z, grid, half_width, "magma")
    frames = list(range(0, len(a["t"]), every))
    mm = 1e3
    goals = np.asarray(a["goals"])
    K = goals.shape[0]
    for i in range(K):
        G = _triangle_outline(tri, *goals[i]) * mm
        ax.fill(G[:, 0], G[:, 1], color=_COLORS[i % len(_COLORS)], alpha=0.25)
    slot = a["slot"][-1]  # each triangle drawn in the colour of the goal it was given
    colour = [_COLORS[int(slot[i]) % len(_COLORS)] if slot[i] >= 0 else "white" for i in range(K)]
    lines = [ax.plot([], [], "-", color=colour[i], lw=1.6)[0] for i in range(K)]
    hp, = ax.plot([], [], ".", color="#7fdbff", ms=6)
    second = a.get("second_point")
    hs, = ax.plot([], [], "o", mfc="none", mec="#7fdbff", ms=6, mew=1.2)
    label = ax.text(0.02, 0.96, "", transform=ax.transAxes, color="white", va="top", fontsize=9)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    fig.tight_layout()

    def draw(k: int):
        im.set_data(np.abs(M @ np.exp(1j * a["phases"][k])).reshape(grid, grid))
        for i, ln in enumerate(lines):
            P = _triangle_outline(tri, *a["true"][k, i]) * mm
            ln.set_data(P[:, 0], P[:, 1])
        p = a["points"][k]
        ok = np.isfinite(p[:, 0])
        hp.set_data(p[ok, 0] * mm, p[ok, 1] * mm)
        if second is not None:
            q = second[k]
            on = np.isfinite(q[:, 0])
            hs.set_data(q[on, 0] * mm, q[on, 1] * mm)
        label.set_text(f"t = {a['t'][k]:5.1f} s")
        return [im, hp, hs, label, *lines]

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(str(out), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return len(frames)


def plot_identification(result: dict, out: str | Path) -> None:
    """Thesis figures 4.4 and 5.4: the parameters identified at each iteration, with the
    thesis's values (dotted) and, for the idealised actuator, the plant's true ones (dashed)."""
    plt = _plt()
    names = list(result["final"])
    fig, axes = plt.subplots(len(names), 2, figsize=(9, 2.8 * len(names)), dpi=110, squeeze=False)
    its = [h["iteration"] for h in result["history"]]
    for r, name in enumerate(names):
        for c, key in enumerate(("d", "g")):
            ax = axes[r, c]
            first = result["history"][0]["used"][name][key]
            vals = [first] + [h["identified"][name][key] for h in result["history"]]
            ax.plot([0] + its, vals, "o-", color=_COLORS[r], lw=1.2, label="estimate (0: first guess)")
            ax.axhline(result["thesis"][name][key], color="0.4", ls=":", lw=1, label="thesis")
            ax.axhline(result["final"][name][key], color=_COLORS[r], ls="-", lw=0.8, alpha=0.6,
                       label="final (mean of iterations 2-)")
            if "plant" in result:
                ax.axhline(result["plant"][name][key], color="k", ls="--", lw=1, label="plant (known)")
            units = {"sphere-amplitude": "m/s^2 per Pa", "sphere-gradient": "m/s^2 per Pa^2/m"}
            unit = "(1/s)" if key == "d" else f"({units[result['model']]})" if result["model"] in units else ""
            label = key if name == "axis" else f"{key} {name}"
            ax.set_ylabel(f"{label} {unit}".strip())
            ax.set_xlabel("iteration")
            ax.grid(alpha=0.3)
            ax.set_xticks([0] + its)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"iterative identification, {result['model']} ({result['actuator']} actuator)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_innovation_autocovariance(curves: dict[str, dict[str, np.ndarray]], out: str | Path, title: str = "") -> None:
    """Thesis figures 4.5 and 5.5: the normalised autocovariance of the innovation sequence
    against the lag for the chosen process noise and its neighbours, one panel per subsystem.
    ``curves``: subsystem -> {label: autocovariance over lags 0..L}."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(curves), figsize=(5.2 * len(curves), 3.4), dpi=110, squeeze=False)
    for ax, (name, lines) in zip(axes[0], curves.items()):
        for m, (label, c) in enumerate(lines.items()):
            lags = np.arange(len(c))
            ax.plot(lags, c, "o-", ms=3, lw=1, color=_COLORS[m], label=label)
        n = max(len(c) for c in lines.values())
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlim(-0.5, n - 0.5)
        ax.set_xlabel("lag (periods)")
        ax.set_ylabel("normalised autocovariance")
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


#: The thesis's four triangles on the real rig assembled within 16 s (figure 6.2).
THESIS_ASSEMBLY_S = 16.0


def plot_assembly_times(results: list[dict], out: str | Path, thesis_s: float = THESIS_ASSEMBLY_S) -> dict[str, dict]:
    """The share of seeds assembled by each time, one curve per benchmark result (an
    ``acouman bench assembly --json`` file each: a formation on a set of seeds), against the
    thesis's 16 s and each result's deadline.

    Returns, per curve label, the seeds, the share within the deadline and the median time of
    the seeds that assembled within it.
    """
    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [3, 2]})
    summary: dict[str, dict] = {}
    labels, data = [], []
    for i, res in enumerate(results):
        st = res.get("settings", {})
        runs = res.get("runs", [])
        seeds = [int(r["seed"]) for r in runs]
        name = Path(str(st.get("formation", "?"))).stem
        span = f"seeds {min(seeds)}-{max(seeds)}" if seeds else "no seeds"
        label = f"{name}, {span}"
        deadline = float(st.get("deadline", 30.0))
        times = np.sort([float(r["time_s"]) for r in runs if r.get("assembled") and r.get("time_s") is not None])
        n = max(len(runs), 1)
        colour = _COLORS[i % len(_COLORS)]
        if times.size:
            ax.step(np.concatenate([[0.0], times]), np.arange(times.size + 1) / n * 100, where="post",
                    color=colour, lw=1.8, label=f"{label} ({len(runs)} runs)")
        ax.axvline(deadline, color=colour, ls=":", lw=1)
        within = times[times <= deadline]
        summary[label] = {"runs": len(runs), "within_deadline": int(within.size), "deadline_s": deadline,
                          "share": within.size / n, "median_s": float(np.median(within)) if within.size else None}
        labels.append(label)
        data.append(times if times.size else np.array([np.nan]))
    ax.axvline(thesis_s, color="k", ls="--", lw=1.2, label=f"thesis, real rig: {thesis_s:g} s")
    ax.set_xlabel("assembled by (s of simulated time)")
    ax.set_ylabel("seeds assembled (%)")
    ax.set_ylim(0, 100)
    ax.set_xlim(0, max([float(r.get("settings", {}).get("duration", 40)) for r in results] + [thesis_s + 5]))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    boxes = [d[np.isfinite(d)] if np.isfinite(d).any() else [np.nan] for d in data]
    try:  # matplotlib >= 3.10 names the orientation; earlier ones take vert
        bx.boxplot(boxes, orientation="horizontal")
    except TypeError:
        bx.boxplot(boxes, vert=False)
    bx.set_yticks(range(1, len(labels) + 1))
    bx.set_yticklabels([l.replace(", ", "\n") for l in labels], fontsize=8)
    bx.axvline(thesis_s, color="k", ls="--", lw=1.2)
    bx.set_xlabel("assembly time of the seeds that assembled (s)")
    bx.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(str(out), dpi=110)
    plt.close(fig)
    return summary


def formation_offsets(log_path: str | Path, near_position: float = 0.003,
                      near_orientation: float = np.radians(10.0)) -> dict[str, np.ndarray] | None:
    """The pieces' offsets against each other in an assembly run, from the first period in
    which every piece lay within ``near_position`` and ``near_orientation`` of its goal (the
    formation closed; orientations modulo the triangle's rotational symmetry, as in the run's
    summary) to the end.

    Returns
    -------
    dict or None
        ``t`` (s since closing) and ``offset`` (m): each period's largest
        :func:`~acouman.control.assembler.rigid_residuals` of the true poses; None for a run
        that never closed or a log without the true poses or the formation.
    """
    from ..control.assembler import rigid_residuals
    from ..control.assembly import symmetry_period
    from ..control.triangles import Triangle
    from ..experiments.summaries import at_goals

    a, cfg = load_log(log_path)
    if "true" not in a or "goals" not in a or "slot" not in a or "formation" not in cfg:
        return None
    t, q, goals = a["t"], a["true"], a["goals"]
    slot = a["slot"][-1]
    if (slot < 0).any():
        return None
    G = goals[slot]  # by object
    d = cfg["formation"]["triangle"]
    period = symmetry_period(Triangle(float(d["base"]), float(d["height"])))
    with np.errstate(invalid="ignore"):
        near = at_goals(G, q, near_position, near_orientation, period).all(axis=1)
    if not near.any():
        return None
    k = int(np.argmax(near))
    off = rigid_residuals(q[k:], G).max(axis=1)
    return {"t": t[k:] - t[k], "offset": off}


def _median(values: list[float]) -> float | None:
    return float(np.median(values)) if values else None


def plot_assembly_offsets(results: list[dict], out: str | Path, after_s: float = 2.0) -> dict[str, dict]:
    """How far the pieces of each closed formation sit off each other (their offsets once
    the best rigid motion is taken out), against the time since the formation closed, one
    line per run (red: not assembled within the deadline), for every run of the results
    (``acouman bench assembly --json`` files) whose log is still there.

    Returns, per result label, the runs drawn, and the median largest offset ``after_s``
    after closing and at the end, for the runs that succeeded and those that did not.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 4.2), squeeze=False)
    summary: dict[str, dict] = {}
    for ax, res in zip(axes[0], results):
        st = res.get("settings", {})
        runs = res.get("runs", [])
        seeds = [int(r["seed"]) for r in runs]
        name = Path(str(st.get("formation", "?"))).stem
        label = f"{name}, seeds {min(seeds)}-{max(seeds)}" if seeds else name
        early: dict[bool, list[float]] = {True: [], False: []}
        end: dict[bool, list[float]] = {True: [], False: []}
        drawn = 0
        for r in runs:
            log = r.get("log")
            if not log or not Path(log).exists():
                continue
            o = formation_offsets(log)
            if o is None:
                continue
            ok = bool(r.get("success"))
            ax.plot(o["t"], o["offset"] * 1e3, color="#1f77b4" if ok else "#d62728", lw=0.6, alpha=0.5)
            i = int(np.searchsorted(o["t"], after_s))
            if i < len(o["t"]):
                early[ok].append(float(o["offset"][i]) * 1e3)
                end[ok].append(float(o["offset"][-1]) * 1e3)
            drawn += 1
        summary[label] = {"runs": drawn, **{key: {"n": len(end[ok]), "after_mm": _median(early[ok]),
                                                  "end_mm": _median(end[ok])}
                                            for key, ok in (("succeeded", True), ("failed", False))}}
        ax.axhline(1.5, color="k", ls="--", lw=1, label="position tolerance 1.5 mm")
        ax.plot([], [], color="#1f77b4", label=f"assembled in time ({len(end[True])})")
        ax.plot([], [], color="#d62728", label=f"not ({len(end[False])})")
        ax.set_xlabel("s since every piece came within 3 mm and 10 degrees of its goal")
        ax.set_ylabel("largest offset of a piece against the others (mm)")
        ax.set_title(label, fontsize=10)
        ax.set_ylim(0, 4)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(str(out), dpi=110)
    plt.close(fig)
    return summary
