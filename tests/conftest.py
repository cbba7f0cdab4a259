"""Shared fixtures, the tables of tolerances the suite uses, and helpers to read figures.

Tolerances
----------
One table per subject (``TOL_FIELD``, ``TOL_PROBLEMS``, ``TOL_SOLVERS``, ``TOL_CODEGEN``,
``TOL_CONTROL``, ``TOL_PLANAR``, ``TOL_ASSEMBLY``, ``TOL_SIMULATION``, ``TOL_IDENTIFY``,
``TOL_VISION``). Each entry is named for what it bounds and says why it is that size (what was
measured, where that is known). Relative unless the name or the comment gives a unit. A
tolerance is slack for numerical or statistical error between two things that should agree;
a threshold that is itself the behaviour under test (the 2500 Pa cap, an RMS target, exit code
2, a 40 ms budget) is written where it is tested, not here. ``TOL`` is every table merged
(names are unique across tables), for code that imports the one table.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from acouman.array import TransducerArray

# ------------------------------------------------------------------------- property-based tests
# The suite's property-based tests (broken files, line faults) draw the same examples on every
# run, so that the suite passes or fails by the code alone. ACOUMAN_HYPOTHESIS=explore draws
# new ones on each run, to look for inputs nobody has tried yet; a failure found that way
# prints its example, which then belongs in a test of its own.
import os  # noqa: E402

from hypothesis import settings as _hypothesis_settings  # noqa: E402

_hypothesis_settings.register_profile("deterministic", derandomize=True, database=None)
_hypothesis_settings.register_profile("explore", derandomize=False)
_hypothesis_settings.load_profile(os.environ.get("ACOUMAN_HYPOTHESIS", "deterministic"))

# ------------------------------------------------------------------------------------ tolerances

#: The piston model, its derivatives and the directivity table (test_field.py, test_array.py).
TOL_FIELD = {
    "wavenumber_quoted": 1e-3,  # 1/m, absolute: 732.733 is quoted to three decimals
    "model_vs_direct": 1e-12,  # vectorised piston model against a scalar direct summation
    "on_axis_closed_form": 1e-14,  # one transducer on its axis against 5/d exp(i(kd + phi)): one product
    "focus_sum_of_moduli": 1e-12,  # a focus adds 256 moduli in phase: round-off of the sum only
    "fd_first": 1e-6,  # central differences (h = 1 um), first derivatives
    "fd_second": 1e-5,  # central differences of analytic first derivatives
    "rotation_invariance": 1e-12,  # |P| of a rotated scene: round-off of the rotation
    "appendix_b": 1e-12,  # real formulas of appendix B against complex evaluation
    "table_directivity": 5e-4,  # absolute on D, 32 samples: measured 4.4e-4 (docs/field-model.md)
    "table_propagator": 3e-3,  # any single propagator, 32 samples: measured 0.15 % (docs/field-model.md)
    "table_focus": 1e-4,  # focus amplitude, 32 samples: measured 4.8e-5 (docs/field-model.md)
    "series_switch": 1e-6,  # D and dD/ds either side of the series/Bessel switch at s ka = 1e-3
    "series_switch_second": 1e-5,  # d2D/ds2 either side of it: a second derivative, ten times the slack
    "focus_offset_m": 2e-4,  # m: the maximum of an off-axis focus (a tilted beam) sits this near its point
}

#: Criteria: derivatives, the generated Python (test_problems.py).
TOL_PROBLEMS = {
    "jacobian_fd": 1e-6,  # phase Jacobians against central differences (h = 1e-6 rad), of max |J|
    "feature_jacobian_fd": 1e-5,  # feature Jacobians against central differences, h = 1e-3 on features ~1e3
    "scale_floor": 1e-12,  # floor of max |J| in the two above, for a Jacobian that is all zero
    "backend_equal": 1e-12,  # generated Python against the CasADi function
    "backend_equal_abs": 1e-14,  # absolute part of the same (times max |J| for Jacobians): residuals near 0
    "pyfunc_ops": 1e-14,  # rtol and atol: every SX operation in generated Python against CasADi (same libm)
}

#: Field-shaping solvers and what a solve achieves (test_solvers.py; also test_problems.py,
#: test_cli.py, test_codegen.py where they check a solve's outcome).
TOL_SOLVERS = {
    "lm_step": 1e-9,  # kernel-trick step against the dense normal equations
    "lm_step_qp": 1e-6,  # against CVXPY/OSQP solutions of the same subproblem
    "solve_residual": 1e-4,  # the solvers' stopping tolerance on the dimensionless residuals (the default)
    "achieved": 5e-4,  # achieved amplitude (rel) and gradient (times GRADIENT_CAP) of a converged solve
    # the same, as the user sees it (CLI, registration, examples): a stop at |r| <= 1e-4 puts an
    # amplitude within 5e-5 of its target; 1e-3 also covers criteria whose residuals mix terms
    "target_met": 1e-3,
    "tight_stop": 1e-8,  # stopping tolerance given to LM and scipy least_squares to compare them
    "tight_residual_norm": 1e-7,  # ||r|| after that stop: at most 12 residuals of 1e-8 make 3.5e-8
    "solvers_agree": 1e-6,  # LM against least_squares: amplitudes (rel), gradients (times GRADIENT_CAP)
    "true_max_curvature": 1e-3,  # slack on true_max's curvature bound (0.05 k^2 |P|^2), met to 1e-4
    "local_max_on_target_m": 1e-5,  # m: local_max and true_max put the maximum within 10 um of its point
    "quantisation_roundoff": 1e-12,  # rad beyond the half degree of rounding to whole degrees
    "quantisation_amplitude": 0.01,  # whole-degree phases change an achieved amplitude by less than 1 %
    "disabled_unchanged": 1e-12,  # rad: disabled transducers keep their phases (round-off of the wrap)
}

#: Generated and compiled code against its symbolic source (test_codegen.py).
TOL_CODEGEN = {
    "double": 1e-10,  # generated C in double against CasADi and the Python: other operation order, -O3
    "float": 1e-4,  # the float build against the same: float32 round-off (6e-8) through the arithmetic
    "no_abs": 1e-300,  # allclose's atol where only the relative tolerance may count (default 1e-8 is huge)
    "float_stop": 1e-3,  # stopping tolerance given to the float LM (residuals in float32)
    "float_vs_double_lm": 2e-3,  # float LM's amplitudes (rel) or gradients (times GRADIENT_CAP): 2 x its stop
    "cross_build": 1e-12,  # aarch64 under qemu against native, same source: rel, and times max |x| abs
    "driver_vs_python_rad": 1e-9,  # rad: the native driver's LM phases against the numpy LM's
    "mpc": 1e-10,  # compiled MPC cost (rel to |J|) and amplitudes (times DP_MAX) against numpy: summation order
    "mpc_float": 1e-4,  # the float MPC build against the numpy QP, the same way: float32 round-off
    "cost_floor": 1e-12,  # floor of |J| above, for a cost that is 0
    "rows_double": 1e-12,  # compiled propagator rows (rel to each row's max) against acouman.field.propagators
    "rows_float": 1e-5,  # the float build's rows: float32 storage (6e-8) of the double geometry
    "shape_rad": 1e-12,  # rad: the end-to-end compiled shaping's phases against the numpy path (measured 2.4e-13)
    "shape_field": 1e-12,  # achieved |P| and grad |P|^2 of the compiled call against the numpy solution's, rel
}

#: Axis models, LQR, Kalman prediction, trajectories (test_control.py).
TOL_CONTROL = {
    "dlqr_vs_riccati": 1e-8,  # dlqr_gain against scipy's discrete Riccati solution
    "r_rule_peak": 1e-9,  # the R rule puts the 10 mm step's peak input on u_max: round-off above it
    "dlqe": 1e-6,  # Kalman covariance against python-control's dlqe
    "predictor_exact_m": 1e-6,  # m: exact model, no noise: the prediction is the current state
    "on_axis_m": 1e-9,  # m: a ball moved along x gets its high-pressure point at y = 0
    "velocity_fd_m_s": 1e-8,  # m/s: trajectory velocity against central differences (h = 1 us)
    # the vectorised sphere controller, predictor and trajectory against their references:
    # the same operations in the same order (measured identical, bit for bit); rel, and
    # times the largest |value| abs
    "vectorised_vs_reference": 1e-12,
}

#: Planar objects: pseudo-forces, LQR selection, the MPC QP and AGP (test_planar.py; the MPC
#: benchmark in test_triangles_sim.py).
TOL_PLANAR = {
    "quadrature": 1e-9,  # volume pseudo-force, 24 against 96 nodes (converged; rtol)
    "quadrature_abs": 1e-12,  # its absolute part, for components near 0
    "symmetric_force": 1e-12,  # the sideways force of a point on the symmetry axis (round-off)
    "symmetric_torque": 1e-14,  # the torque of a point on the symmetry axis (round-off)
    "far_field": 1e-3,  # at 1 m a 35 mm triangle is a point charge to (size / distance)^2 ~ 1e-3
    "selection_no_worse": 1e-9,  # the fast LQR selection's cost against the exhaustive one: rel and abs
    "selection_equal": 1e-6,  # and equal to it: rel and abs
    "qp_construction": 1e-12,  # block-structured against dense condensed QP: rel, and of max |H|, |F|
    "qp_references": 1e-8,  # exact QP solvers agree to this (of DP_MAX); AGP never beats them by more
    "agp_suboptimality": 1e-3,  # AGP with 35 iterations (the thesis's count): relative suboptimality
    "suboptimality_floor": 1e-6,  # of the objective's range over the box, for J* near 0
    "orbit": 1e-12,  # the orbit trajectory's start poses (round-off of cos, sin)
    # PSO (30 particles, 60 iterations) on a planted 5 x 300 sequence: squared index error left,
    # measured 14 (the rng fixture's seed) and 0-2 (seeds 0-4); a random sequence costs ~3.8e4
    "pso_planted_cost": 50.0,
}

#: Formations, planners, contact and adhesion (test_assembly.py).
TOL_ASSEMBLY = {
    "separation_m": 1e-12,  # m: separation of two placed triangles against the gap they were placed at
    "formation_lengths_m": 1e-6,  # m: contact lengths; the goals in the file have 7 decimals
    "waiting_separation_m": 1e-4,  # m: separation at a waiting position against the waiting distance
    # (measured 7e-8 on four-triangles.toml, whose goals have 7 decimals)
    "symmetric": 1e-12,  # sideways repulsion of an object on the line of centres (round-off)
    "staging_roundoff_m": 1e-12,  # m: a staging position is at most staging_distance out
    "no_sideways": 1e-9,  # sideways planner step without swirl, objects in line (round-off)
    "weld_drift_m": 1e-4,  # m: a welded pair dragged 5 mm keeps its relative distance to this
    "capillary_alignment_deg": 0.5,  # degrees: facing edges aligned by capillary attraction from 2.3
}

#: The simulated rig and simulated runs: plants, cameras, logs, sub-aperture foci
#: (test_simulation.py, test_triangles_sim.py).
TOL_SIMULATION = {
    "waterline_m": 2e-5,  # m: the polypropylene ball's waterline radius, 3.97 mm as quoted
    "footprint_vs_area": 0.02,  # rim formula (16 points) against a 201 x 201 area average: rel, of max
    "free_drift": 1e-9,  # drag-only motion against its closed form (exact integration)
    "ball_contact_m": 1e-9,  # m: two balls resolved to touching, 10 mm apart
    "wall_m": 1e-12,  # m: a ball pushed inside the pool wall
    "camera_miss_fraction": 0.02,  # misses of p = 0.1 over 5000 frames: 4.7 standard deviations
    "camera_variance": 0.1,  # noise variance over ~4500 frames: 4.7 standard deviations (sqrt(2/4500))
    "camera_bias_m": 1e-4,  # m: mean of the noise: 1e-4 is 6 standard deviations of the mean
    "whole_degrees_deg": 1e-9,  # degrees: logged phases are whole degrees (conversion round-off)
    "wrench_vs_area": 0.03,  # boundary-integral force against a 200 x 200 area integral: rel, of max
    "torque_vs_area": 0.05,  # the same for the torque
    "subaperture_reach": 0.98,  # a sub-aperture focus reaches this fraction of its amplitude (from below)
    # the plant's vectorised evaluation against the implementation it replaced (rounding only)
    "cis_abs": 1e-15,  # table-and-series cos/sin against numpy's: measured 5.6e-16 up to |x| = 2e5
    "surface_vs_propagators": 1e-12,  # |P|^2 and the directivity series, rel. of max: measured 2e-15
    "plant_field_vs_reference": 1e-12,  # footprint gradient, triangle wrench, rel. of max: measured 1e-14
    "contact_vs_reference": 1e-12,  # contact accelerations, rel. of the largest part: measured 5e-14
    "plant_run_m": 1e-9,  # m: seeded 100-period runs of the new and the reference plant
    "plant_run_rad": 1e-9,  # rad: the same, the triangles' orientations
    "subaperture_roundoff_pa": 1e-9,  # Pa above the requested amplitude (round-off)
    "subaperture_invariance": 0.10,  # body-frame wrench of a sub-aperture focus, two triangle poses: rel
    "subaperture_pair_reach": 0.8,  # two capped foci 12-30 mm apart keep this of the cap (measured 0.84)
}

#: Identification and Kalman tuning (test_identify.py).
TOL_IDENTIFY = {
    "van_loan": 1e-9,  # Van Loan's W against numerical integration (rtol)
    "van_loan_abs": 1e-18,  # its absolute part: W's entries are ~1e-7 and smaller
    "parameters": 0.05,  # identified d and g: measured within 1 % (exact model), 0.6 % (spheres on the
    # simulated rig, idealised actuator), 1.3 % (triangles), within 5 % after iterating
    "output_error_ratio": 0.02,  # the output-error method's g / d
    "output_error_d": 0.15,  # its d alone: scatters up to about 8 % from seed to seed (measured)
    "white_noise_whiteness": 0.03,  # 5000 white samples: mean |autocovariance| ~0.8 / sqrt(5000) = 0.011
    "moving_average_whiteness": 0.02,  # absolute, around the 0.225 of a 10-sample moving average
    "kalman_q_factor": 10.0,  # the whitest predictor's q within a factor 10 of the true q (grid of 10^0.5)
    "variance_at_rest": 0.1,  # variance of 1000 samples: sqrt(2 / 1000) = 4.5 % standard deviation
    "tuned_whiteness": 0.2,  # whiteness with the tuned W: measured 0.033-0.039 (a triangle on a 20 s
    # orbit), 0.057 (one ball held for 8 s)
    "roundoff": 1e-12,  # slack on an inequality that holds exactly (a mean of |means| <= the mean of |.|)
}

#: Position sensing: calibration and the detector on rendered frames (test_vision.py).
TOL_VISION = {
    "calibration_m": 5e-5,  # m: the plate calibration's world points against the true homography
    # detect_poses on lossless rendered 480 x 480 frames (0.25 mm per pixel, perspective, tilt up
    # to 0.3 rad), measured over 1350 triangles of 20 x 25 and 30 x 35 mm, 1-4 per frame: centroid
    # within 0.32 px of the image of the true centroid (95 % within 0.17 px), orientation within
    # 1.1 degrees (95 % within 0.8 degrees).
    "pose_px": 0.5,  # px
    "pose_angle_deg": 2.0,  # degrees, modulo 2 pi
    "detect_m": 0.3e-3,  # m: detect (one object, world coordinates) and the rendered balls of a run
    "same_moments_px": 1e-9,  # px, rad: detect_poses and detect on one object use the same moments
}

_TABLES = (TOL_FIELD, TOL_PROBLEMS, TOL_SOLVERS, TOL_CODEGEN, TOL_CONTROL, TOL_PLANAR, TOL_ASSEMBLY,
           TOL_SIMULATION, TOL_IDENTIFY, TOL_VISION)
#: Every table merged, for code that imports the one table.
TOL: dict[str, float] = {}
for _table in _TABLES:
    assert not set(_table) & set(TOL), f"tolerance names repeat across tables: {set(_table) & set(TOL)}"
    TOL.update(_table)

# ------------------------------------------------------------------ named targets used several times

#: The gradient criterion's default ceiling on |P| at the point, Pa (README, acouman criteria).
GRADIENT_CEILING_PA = 2450.0


# ------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def array16() -> TransducerArray:
    return TransducerArray.acouman16()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def random_plane_points(rng: np.random.Generator, n: int, half: float = 0.04, z: float = 0.075,
                        spacing: float = 0.015) -> np.ndarray:
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = np.array([*rng.uniform(-half, half, 2), z])
        if all(np.linalg.norm(p - q) >= spacing for q in pts):
            pts.append(p)
    return np.array(pts)


# ------------------------------------------------------------------------------ reading figures
class SavedFigure:
    """A matplotlib figure as it was saved: maps data coordinates of its axes to pixels."""

    def __init__(self, fig, target) -> None:
        self.fig = fig
        self.target = target
        w, h = fig.get_size_inches() * fig.dpi
        self.width, self.height = round(float(w)), round(float(h))

    @property
    def axes(self) -> list:
        return self.fig.axes

    def to_pixels(self, ax, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(column, row) image coordinates of data points (x, y) of ``ax``."""
        xy = np.column_stack([np.ravel(x), np.ravel(y)]).astype(float)
        d = ax.transData.transform(xy)
        return d[:, 0], self.height - d[:, 1]

    def box(self, ax) -> tuple[int, int, int, int]:
        """(col0, row0, col1, row1) of the axes' plotting area, inside the frame."""
        b = ax.get_window_extent()
        return (int(np.ceil(b.x0)) + 2, int(np.ceil(self.height - b.y1)) + 2,
                int(np.floor(b.x1)) - 2, int(np.floor(self.height - b.y0)) - 2)

    def legend_box(self, ax) -> tuple[int, int, int, int] | None:
        leg = ax.get_legend()
        if leg is None:
            return None
        b = leg.get_window_extent()
        return (int(b.x0) - 2, int(self.height - b.y1) - 2, int(b.x1) + 2, int(self.height - b.y0) + 2)


class FigureLog(list):
    """The figures saved during a test, in order."""

    def to(self, path) -> SavedFigure:
        """The figure saved to ``path`` (the last one, if several were)."""
        path = Path(path).resolve()
        for s in reversed(self):
            if isinstance(s.target, (str, Path)) and Path(s.target).resolve() == path:
                return s
        raise AssertionError(f"no figure was saved to {path}; saved: {[s.target for s in self]}")

    def animations(self) -> list[SavedFigure]:
        """Figures saved as animation frames (into memory), one entry per figure."""
        seen, out = set(), []
        for s in self:
            if not isinstance(s.target, (str, Path)) and id(s.fig) not in seen:
                seen.add(id(s.fig))
                out.append(s)
        return out


@pytest.fixture
def saved_figures(monkeypatch) -> FigureLog:
    """Records every ``Figure.savefig`` of the test (in this process), so that a test can map a
    figure's data coordinates to the pixels of the image that was written."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    log = FigureLog()
    original = Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        result = original(self, fname, *args, **kwargs)
        log.append(SavedFigure(self, fname))
        return result

    monkeypatch.setattr(Figure, "savefig", savefig)
    return log


def read_png(path) -> np.ndarray:
    """RGB of a PNG as floats in [0, 1], shape (rows, cols, 3)."""
    import matplotlib.pyplot as plt

    img = plt.imread(str(path))
    assert img.ndim == 3 and img.shape[2] in (3, 4), f"{path}: not an RGB(A) image"
    return np.asarray(img[:, :, :3], dtype=float)


def read_gif(path) -> list[np.ndarray]:
    """Every frame of a GIF as RGB floats in [0, 1]."""
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        assert im.format == "GIF"
        return [np.asarray(f.convert("RGB"), dtype=float) / 255 for f in ImageSequence.Iterator(im)]


def hex_rgb(colour: str) -> np.ndarray:
    from matplotlib.colors import to_rgb

    return np.array(to_rgb(colour))


def colour_mask(img: np.ndarray, colour, tol: float = 0.12) -> np.ndarray:
    """Pixels within ``tol`` (Euclidean, RGB in [0, 1]) of ``colour``."""
    c = hex_rgb(colour) if isinstance(colour, str) else np.asarray(colour, float)
    return np.linalg.norm(img - c, axis=2) <= tol


def crop(mask: np.ndarray, box, exclude=None) -> np.ndarray:
    """``mask`` with everything outside ``box`` (and inside ``exclude``) cleared."""
    out = np.zeros_like(mask)
    c0, r0, c1, r1 = box
    out[r0:r1 + 1, c0:c1 + 1] = mask[r0:r1 + 1, c0:c1 + 1]
    if exclude is not None:
        c0, r0, c1, r1 = exclude
        out[max(r0, 0):r1 + 1, max(c0, 0):c1 + 1] = False
    return out


def distance_to_curve(shape, cols, rows) -> np.ndarray:
    """Distance in pixels from every pixel to a polyline through the points (NaN breaks it)."""
    from scipy.ndimage import distance_transform_edt

    on = np.zeros(shape, bool)
    cols, rows = np.asarray(cols, float), np.asarray(rows, float)
    for (c0, r0), (c1, r1) in zip(zip(cols[:-1], rows[:-1]), zip(cols[1:], rows[1:])):
        if not np.isfinite([c0, r0, c1, r1]).all():
            continue
        n = int(np.ceil(max(abs(c1 - c0), abs(r1 - r0)) * 2)) + 1
        cc = np.rint(np.linspace(c0, c1, n)).astype(int)
        rr = np.rint(np.linspace(r0, r1, n)).astype(int)
        ok = (cc >= 0) & (cc < shape[1]) & (rr >= 0) & (rr < shape[0])
        on[rr[ok], cc[ok]] = True
    if len(cols) == 1 and np.isfinite([cols[0], rows[0]]).all():
        on[round(float(rows[0])), round(float(cols[0]))] = True
    assert on.any(), "the curve lies outside the image"
    return distance_transform_edt(~on)


def near(mask: np.ndarray, cols, rows, radius: float) -> np.ndarray:
    """For each point: is a pixel of ``mask`` within ``radius`` pixels of it?"""
    from scipy.ndimage import distance_transform_edt

    if not mask.any():
        return np.zeros(np.size(cols), bool)
    d = distance_transform_edt(~mask)
    cc = np.clip(np.rint(cols).astype(int), 0, mask.shape[1] - 1)
    rr = np.clip(np.rint(rows).astype(int), 0, mask.shape[0] - 1)
    return d[rr, cc] <= radius
