"""Figures: the field in the object plane (thesis figures 3.1-3.3) and the benchmark (3.4)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..array import TransducerArray
from ..field import local_maximum, propagators

__all__ = ["plot_field", "plot_benchmark"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_field(
    array: TransducerArray,
    phases: np.ndarray,
    points: np.ndarray,
    out: str | Path,
    *,
    z: float | None = None,
    extent: float | None = None,
    resolution: float | None = None,
    title: str = "",
    arrows: int = 17,
) -> dict[str, Any]:
    """Write a PNG of |P| in a horizontal plane with gradient arrows, targets and maxima.

    Parameters
    ----------
    array : TransducerArray
    phases : ndarray (N,)
        Phases, rad.
    points : ndarray (K, 3)
        Control points, m; drawn as green crosses. The local maximum of |P| nearest each
        (within 5 mm) is drawn as a red circle.
    out : path
        PNG file to write.
    z : float, optional
        Height of the plane; default the first point's z.
    extent : float, optional
        Half-width of a square centred on the array, m; default a square around the points
        reaching 15 mm beyond the outermost one.
    resolution : float, optional
        Grid spacing, m; default 1/300 of the width shown.
    title : str
        Figure title.
    arrows : int
        Arrows per side for the gradient of |P|^2.

    Returns
    -------
    dict
        ``maxima`` (K, 3) in m (NaN where none was found) and ``peak`` (largest |P| shown, Pa).
    """
    plt = _pyplot()
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    z = float(pts[0, 2]) if z is None else float(z)
    if extent is None:  # a square around the points, 15 mm beyond the outermost
        extent = float(np.abs(pts[:, :2] - pts[:, :2].mean(axis=0)).max()) + 15e-3
        centre = pts[:, :2].mean(axis=0)
    else:
        centre = np.zeros(2)
    if resolution is None:
        resolution = 2 * extent / 300
    n = int(round(2 * extent / resolution)) + 1
    xs = np.linspace(-extent, extent, n) + centre[0]
    ys = np.linspace(-extent, extent, n) + centre[1]
    X, Y = np.meshgrid(xs, ys)
    grid = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
    u = np.exp(1j * np.asarray(phases, dtype=float))
    amp = np.empty(X.size)
    for s in range(0, X.size, 4096):
        amp[s : s + 4096] = np.abs(propagators(array, grid[s : s + 4096], 0).m @ u)
    amp = amp.reshape(X.shape)

    xa = np.linspace(-extent, extent, arrows) + centre[0]
    ya = np.linspace(-extent, extent, arrows) + centre[1]
    XA, YA = np.meshgrid(xa, ya)
    ga = np.column_stack([XA.ravel(), YA.ravel(), np.full(XA.size, z)])
    prop = propagators(array, ga, 1)
    p = prop.m @ u
    dp = prop.dm[:, :2] @ u
    grad = 2.0 * np.real(np.conj(p)[:, None] * dp)

    maxima = np.array([local_maximum(array, phases, pt) for pt in pts])

    fig, ax = plt.subplots(figsize=(6.4, 5.4), dpi=120)
    mm = 1e3
    box = [xs[0] * mm, xs[-1] * mm, ys[0] * mm, ys[-1] * mm]
    im = ax.imshow(amp, origin="lower", extent=box, cmap="viridis")
    fig.colorbar(im, ax=ax, label="|P| (Pa)")
    ax.quiver(ga[:, 0] * mm, ga[:, 1] * mm, grad[:, 0], grad[:, 1], color="#4aa3ff", width=0.003)
    ax.plot(pts[:, 0] * mm, pts[:, 1] * mm, "x", color="#2ecc40", ms=11, mew=2.5, label="target")
    ok = np.all(np.isfinite(maxima), axis=1)
    if ok.any():
        ax.plot(maxima[ok, 0] * mm, maxima[ok, 1] * mm, "o", mfc="none", mec="#ff4136", ms=12, mew=2,
                label="local maximum")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title or f"|P| at z = {z * mm:g} mm")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return {"maxima": maxima, "peak": float(amp.max())}


def plot_benchmark(cases: Sequence[dict[str, Any]], out: str | Path) -> None:
    """Figure 3.4: solve time against the number of points, per criterion and solver.

    Dashed lines through the medians; error bars from minimum to maximum.
    """
    plt = _pyplot()
    crits = sorted({c["criterion"] for c in cases})
    solvers = sorted({c["solver"] for c in cases})
    fig, axes = plt.subplots(1, len(crits), figsize=(3.6 * len(crits), 3.6), dpi=120, squeeze=False,
                             sharey=True)
    for ax, crit in zip(axes[0], crits):
        for k, solver in enumerate(solvers):
            rows = sorted((c for c in cases if c["criterion"] == crit and c["solver"] == solver),
                          key=lambda c: c["n_points"])
            if not rows:
                continue
            n = np.array([r["n_points"] for r in rows]) + (k - (len(solvers) - 1) / 2) * 0.08
            med = np.array([r["median_s"] for r in rows]) * 1e3
            lo = med - np.array([r["min_s"] for r in rows]) * 1e3
            hi = np.array([r["max_s"] for r in rows]) * 1e3 - med
            ax.errorbar(n, med, yerr=[lo, hi], fmt="o--", capsize=3, label=solver)
        ax.set_yscale("log")
        ax.set_title(crit)
        ax.set_xlabel("points")
        ax.set_xticks(sorted({c["n_points"] for c in cases}))
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("solve time (ms)")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def plot_pseudo_forces(out: str | Path, table=None, stride: int = 6) -> None:
    """Figure 5.2: the three pseudo-force models around the triangle; markers show the
    pseudo-torque (circle positive, cross negative, size growing with magnitude)."""
    from ..control.triangles import LookupTable, Triangle, pseudo_force

    plt = _pyplot()
    tri = (table.triangle if table is not None else Triangle())
    pts = (table.points if table is not None else LookupTable(tri).points)[::stride]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.6), dpi=110)
    V = np.vstack([tri.vertices, tri.vertices[:1]]) * 1e3
    for ax, model, title in zip(axes, ("volume", "edges", "closest"),
                                ("full volume (5.5)", "exposed edges (5.6)", "closest point (5.7)")):
        vals = pseudo_force(tri, pts, model)
        f = vals[:, :2] / np.abs(vals[:, :2]).max()
        tau = vals[:, 2] / max(np.abs(vals[:, 2]).max(), 1e-300)
        ax.fill(V[:, 0], V[:, 1], color="#dddddd", ec="k")
        ax.quiver(pts[:, 0] * 1e3, pts[:, 1] * 1e3, f[:, 0], f[:, 1], color="#1f77b4", scale=8)
        pos, neg = tau > 0, tau < 0
        ax.scatter(pts[pos, 0] * 1e3, pts[pos, 1] * 1e3, s=200 * np.abs(tau[pos]) + 4, facecolors="none",
                   edgecolors="#d62728", label="torque > 0")
        ax.scatter(pts[neg, 0] * 1e3, pts[neg, 1] * 1e3, s=200 * np.abs(tau[neg]) + 4, marker="x", c="#d62728",
                   label="torque < 0")
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("x (mm)")
    axes[0].set_ylabel("y (mm)")
    axes[0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
