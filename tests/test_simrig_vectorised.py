"""The simulated rig's vectorised evaluation against the implementation it replaced.

The plant's field evaluation (:func:`acouman.simrig.surface.surface_abs2`, the footprint
gradient, the triangle wrench) and the triangle contacts were rewritten for speed; the first
versions are kept as references (``*_reference``). Each new function is compared with its
reference at random inputs, and seeded runs of each plant with the references patched in must
follow the same trajectory.
"""

from __future__ import annotations

import copy
import math
from types import SimpleNamespace

import numpy as np
import pytest

from acouman.array import TransducerArray
from acouman.control.triangles import Triangle
from acouman.errors import InputError
from acouman.field import focus_phases, propagators
from acouman.simrig import plants
from acouman.simrig.contact import TriangleContacts
from acouman.simrig.plants import (
    PlantConfig,
    SpherePlant,
    TrianglePlant,
    TrianglePlantConfig,
    footprint_gradient,
    footprint_gradient_reference,
    triangle_wrench,
    triangle_wrench_reference,
)
from acouman.simrig.surface import cis, directivity_series, surface_abs2

from .conftest import TOL_SIMULATION

Z = 0.075
H = Triangle().height


def _rel(new: np.ndarray, ref: np.ndarray) -> float:
    """Largest difference relative to the largest reference value."""
    return float(np.abs(np.asarray(new) - np.asarray(ref)).max() / np.abs(ref).max())


def test_cis_matches_cos_and_sin(rng):
    for x in (rng.uniform(-2e5, 2e5, 20000), rng.uniform(-7.0, 7.0, 20000), np.array([0.0, -0.0, 1e-300])):
        c, s = cis(x)
        assert np.abs(c - np.cos(x)).max() <= TOL_SIMULATION["cis_abs"]
        assert np.abs(s - np.sin(x)).max() <= TOL_SIMULATION["cis_abs"]
    with pytest.raises(InputError, match="below"):
        cis(np.array([1e9]))
    with pytest.raises(InputError):
        cis(np.array([np.nan]))


def test_directivity_series_matches_the_bessel_directivity():
    from acouman.field import directivity

    ka = TransducerArray.acouman16().constants.wavenumber * 0.005
    sigma = np.linspace(0.0, 1.0, 2001)
    c = directivity_series(ka)
    assert np.abs(np.polyval(c, sigma) - directivity(np.sqrt(sigma), ka)[0]).max() <= TOL_SIMULATION["surface_vs_propagators"]
    # fewer terms for a smaller largest sigma, and still within the bound there
    short = directivity_series(ka, 0.3)
    assert len(short) < len(c)
    s3 = sigma[sigma <= 0.3]
    assert np.abs(np.polyval(short, s3) - directivity(np.sqrt(s3), ka)[0]).max() <= TOL_SIMULATION["surface_vs_propagators"]


def _tilted_array(rng) -> TransducerArray:
    a = TransducerArray.acouman16()
    nrm = np.column_stack([rng.normal(0, 0.2, (a.n, 2)), np.ones(a.n)])
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    pos = a.positions + np.column_stack([np.zeros((a.n, 2)), rng.uniform(-0.01, 0.01, a.n)])
    return TransducerArray(pos, nrm, rng.random(a.n) > 0.2, a.constants, "tilted")


@pytest.mark.parametrize("precision,backend", [("double", "c"), ("double", "numpy"), ("single", "numpy")])
def test_surface_abs2_matches_the_propagators(array16, rng, precision, backend):
    """The compiled kernel and the numpy code (the reference kept), against the propagators."""
    off = array16.with_enabled(rng.random(array16.n) > 0.3)
    for arr in (array16, off, _tilted_array(rng)):
        # near the array and far across it (grazing incidence), one point level with the array
        pts = np.vstack([np.column_stack([rng.uniform(-0.06, 0.06, (60, 2)), rng.uniform(0.02, 0.12, 60)]),
                         [[0.4, -0.3, 0.05], [0.0, 0.3, 0.0], [0.01, 0.02, Z]]])
        for phases in (rng.uniform(0, 2 * np.pi, arr.n), focus_phases(arr, [[0.01, 0.0, Z]])):
            ref = np.abs(propagators(arr, pts, phase_precision=precision).m @ np.exp(1j * phases)) ** 2
            got = surface_abs2(arr, phases, pts, precision, backend=backend)
            assert _rel(got, ref) <= TOL_SIMULATION["surface_vs_propagators"]
    with pytest.raises(InputError, match="phases"):
        surface_abs2(array16, np.zeros(3), pts, backend=backend)
    with pytest.raises(InputError, match="coincides"):
        surface_abs2(array16, np.zeros(array16.n), array16.positions[:2], backend=backend)
    with pytest.raises(InputError, match="finite|coincides"):
        surface_abs2(array16, np.zeros(array16.n), [[np.nan, 0.0, Z]], backend=backend)
    with pytest.raises(InputError, match="phase_precision"):
        surface_abs2(array16, np.zeros(array16.n), pts, "half")


def test_footprint_gradient_matches_the_reference(array16, rng):
    for n in (1, 3, 7):
        pos = rng.uniform(-0.05, 0.05, (n, 2))
        for phases in (rng.uniform(0, 2 * np.pi, 256), focus_phases(array16, [[*(pos[0] + 0.004), Z]])):
            for rim in (12, 16):
                new = footprint_gradient(array16, phases, pos, 0.004, Z, rim)
                ref = footprint_gradient_reference(array16, phases, pos, 0.004, Z, rim)
                assert new.shape == (n, 2)
                assert _rel(new, ref) <= TOL_SIMULATION["plant_field_vs_reference"]


def test_triangle_wrench_matches_the_reference(array16, rng):
    tri = Triangle()
    V = tri.vertices[::-1].copy()  # the other vertex order (counter-clockwise)
    ccw = SimpleNamespace(vertices=V, _ccw=True, world_vertices=lambda x, y, th: V @ np.array(
        [[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]).T + [x, y])
    assert not tri._ccw
    for shape in (tri, ccw):
        for n in (1, 4):
            poses = np.column_stack([rng.uniform(-0.04, 0.04, (n, 2)), rng.uniform(-7, 7, n)])
            for phases in (rng.uniform(0, 2 * np.pi, 256), focus_phases(array16, [[*(poses[0, :2] + 0.01), Z]])):
                for m in (12, 16):
                    g, c = triangle_wrench(array16, phases, poses, shape, Z, m)
                    g0, c0 = triangle_wrench_reference(array16, phases, poses, shape, Z, m)
                    assert g.shape == (n, 2) and c.shape == (n,)
                    assert _rel(g, g0) <= TOL_SIMULATION["plant_field_vs_reference"]
                    assert _rel(c, c0) <= TOL_SIMULATION["plant_field_vs_reference"]


def _flush_pairs(rng, gap: float = 0.0002, jitter: tuple[float, float] = (2e-4, 0.01)) -> np.ndarray:
    """Four triangles in two base-to-base pairs, a little off flush (poses jittered by
    ``jitter``, m and rad)."""
    q = np.array([[H / 3 + gap, 0.0, 0.0], [-H / 3, 0.0, math.pi],
                  [H / 3 + gap, 0.045, 0.0], [-H / 3, 0.045, math.pi]])
    q += np.column_stack([rng.normal(0, jitter[0], (4, 2)), rng.normal(0, jitter[1], 4)])
    return q


def test_contact_accelerations_match_the_reference(rng):
    tri = Triangle()
    checked_bonds = checked_deep = 0
    for trial in range(40):
        new = TriangleContacts(tri.vertices)
        if trial % 2:  # welded pairs, then moved a little
            q = _flush_pairs(rng, gap=rng.uniform(0.0, 0.0001), jitter=(2e-5, 0.002))
            new.update_bonds(q)
            q += np.column_stack([rng.normal(0, 1e-5, (4, 2)), rng.normal(0, 5e-4, 4)])
        else:
            q = _flush_pairs(rng, gap=rng.uniform(-0.0003, 0.0008) if trial % 4 else rng.uniform(0.0015, 0.004))
        if trial % 5 == 4:  # a corner pushed in deep
            q[1, 0] += 0.002
        ref = copy.deepcopy(new)
        v = np.column_stack([rng.normal(0, 0.003, (4, 2)), rng.normal(0, 0.1, 4)])
        assert np.array_equal(new.pairs(q), new.pairs_reference(q))
        # the bonds' part alone, to rounding of its own size
        b_new, b_ref = np.zeros((4, 3)), np.zeros((4, 3))
        held, held0 = copy.deepcopy(new), copy.deepcopy(ref)
        held._bond_accelerations(q, v, b_new)
        held0._bond_accelerations_reference(q, v, b_ref)
        assert held.bonds.keys() == held0.bonds.keys()
        if held.bonds:
            checked_bonds += 1
            assert _rel(b_new, b_ref) <= TOL_SIMULATION["contact_vs_reference"]
        a = new.accelerations(q, v)
        a0 = ref.accelerations_reference(q, v)
        # bond and contact forces nearly cancel in a welded pair: the total is compared at the
        # scale of its parts
        scale = np.abs(a0).max() + np.abs(b_ref).max()
        assert np.abs(a - a0).max() <= TOL_SIMULATION["contact_vs_reference"] * scale
        assert new.last_penetration == pytest.approx(ref.last_penetration, abs=1e-15)
        assert new.bonds.keys() == ref.bonds.keys() and new.broken == ref.broken
        assert [d[:2] for d in new._deep] == [d[:2] for d in ref._deep]
        for d, d0 in zip(new._deep, ref._deep):
            assert d[2] == pytest.approx(d0[2], abs=1e-15) and np.allclose(d[3], d0[3], rtol=0, atol=1e-15)
        checked_deep += bool(new._deep)
    assert checked_bonds >= 10 and checked_deep >= 4


def test_contact_separation_matches_the_reference(rng):
    moved = 0
    for _ in range(60):
        c = TriangleContacts(Triangle().vertices)
        q = _flush_pairs(rng, gap=rng.uniform(-0.002, 0.002))
        v = rng.normal(0, 0.01, (4, 3))
        q0, v0 = q.copy(), v.copy()
        worst = c.separate(q, v)
        worst0 = c.separate_reference(q0, v0)
        moved += worst0 > c.config.max_penetration
        assert worst == pytest.approx(worst0, abs=1e-15)
        assert np.abs(q - q0).max() <= 1e-15 and np.abs(v - v0).max() <= 1e-15
    assert moved >= 10  # pairs overlapping past the limit were moved apart


@pytest.fixture
def reference_plant(monkeypatch):
    """Patches the reference implementations into the plant's module and the contacts."""

    def use() -> None:
        monkeypatch.setattr(plants, "footprint_gradient", footprint_gradient_reference)
        monkeypatch.setattr(plants, "triangle_wrench", triangle_wrench_reference)
        monkeypatch.setattr(TriangleContacts, "accelerations", TriangleContacts.accelerations_reference)
        monkeypatch.setattr(TriangleContacts, "pairs", TriangleContacts.pairs_reference)
        monkeypatch.setattr(TriangleContacts, "separate", TriangleContacts.separate_reference)
        monkeypatch.setattr(SpherePlant, "_advance_clear", SpherePlant._advance_clear_reference)
        monkeypatch.setattr(SpherePlant, "_resolve_contacts", SpherePlant._resolve_contacts_reference)
        monkeypatch.setattr(TrianglePlant, "_walls", TrianglePlant._walls_reference)

    return use


def _sphere_run(array16, steps: int) -> tuple[np.ndarray, int]:
    cfg = PlantConfig(force_gain=plants.calibrate_force_gain(array16, PlantConfig().footprint))
    start = np.array([[0.0, 0.0], [0.0105, 0.002], [-0.03, 0.04]])
    plant = SpherePlant(array16, start, cfg)
    rng = np.random.default_rng(5)
    out, touching = [], 0
    start = start.copy()
    for k in range(steps):
        # fixed foci on the far sides of balls 0 and 1 push them together, one that moves about
        # beside ball 2 pushes it along; a few periods with outputs off
        pts = [[-0.006, 0.0, Z], [0.0165, 0.002, Z], [*(start[2] + [0.005 * math.cos(0.1 * k), -0.005]), Z]]
        duties = np.ones(array16.n) if k % 10 else (rng.random(array16.n) > 0.5)
        plant.step_driven(focus_phases(array16, pts), duties)
        d = np.linalg.norm(plant.p[0] - plant.p[1])
        touching += d < 2 * cfg.radius + 1e-6
        out.append(plant.p.copy())
    return np.array(out), touching


def _triangle_run(array16, steps: int) -> tuple[np.ndarray, int, int]:
    kt, kr = plants.calibrate_triangle_gains(array16, Triangle())
    plant = TrianglePlant(array16, _flush_pairs(np.random.default_rng(8), 0.0004),
                          TrianglePlantConfig(force_gain=kt, torque_gain=kr))
    rng = np.random.default_rng(9)
    out, most_bonds = [], 0
    for k in range(steps):
        i = k % plant.n
        pts = [[*(plant.q[i, :2] + rng.normal(0, 0.01, 2)), Z]]
        plant.step_driven(focus_phases(array16, pts), np.ones(array16.n))
        most_bonds = max(most_bonds, len(plant.contacts.bonds))
        out.append(plant.q.copy())
    return np.array(out), most_bonds, plant.contacts.broken


@pytest.mark.slow
def test_a_seeded_sphere_run_follows_the_reference_plant(array16, reference_plant):
    new, touching = _sphere_run(array16, 100)
    reference_plant()
    ref, touching0 = _sphere_run(array16, 100)
    assert touching > 5 and touching == touching0  # the run has contacts
    assert np.abs(new - new[0]).max() > 1e-3  # and moves the balls
    assert np.abs(new - ref).max() <= TOL_SIMULATION["plant_run_m"]


@pytest.mark.slow
def test_a_seeded_triangle_run_follows_the_reference_plant(array16, reference_plant):
    new, bonds, broken = _triangle_run(array16, 100)
    reference_plant()
    ref, bonds0, broken0 = _triangle_run(array16, 100)
    assert bonds >= 1 and (bonds, broken) == (bonds0, broken0)  # the run welds pairs
    assert np.abs(new[..., :2] - new[0, :, :2]).max() > 1e-3
    assert np.abs(new[..., :2] - ref[..., :2]).max() <= TOL_SIMULATION["plant_run_m"]
    assert np.abs(new[..., 2] - ref[..., 2]).max() <= TOL_SIMULATION["plant_run_rad"]


def test_the_plant_kernel_is_compiled_and_agrees_with_numpy(array16, rng):
    from acouman.simrig.surface import surface_backend

    assert surface_backend() == "c"
    pts = np.column_stack([rng.uniform(-0.08, 0.08, (300, 2)), rng.uniform(0.01, 0.12, 300)])
    phases = rng.uniform(0, 2 * np.pi, array16.n)
    c, n = surface_abs2(array16, phases, pts), surface_abs2(array16, phases, pts, backend="numpy")
    assert not np.array_equal(c, n)  # two computations, not one
    assert _rel(c, n) <= TOL_SIMULATION["surface_vs_propagators"]
    with pytest.raises(InputError, match="backend"):
        surface_abs2(array16, phases, pts, backend="gpu")


def test_surface_abs2_buffers_are_per_thread(array16, rng):
    from concurrent.futures import ThreadPoolExecutor

    cases = [(rng.uniform(0, 2 * np.pi, 256), np.column_stack([rng.uniform(-0.05, 0.05, (36, 2)), np.full(36, Z)]))
             for _ in range(4)]
    want = [surface_abs2(array16, ph, pts) for ph, pts in cases]

    def work(k: int) -> bool:
        ph, pts = cases[k % 4]
        return all(np.array_equal(surface_abs2(array16, ph, pts), want[k % 4]) for _ in range(30))

    with ThreadPoolExecutor(4) as ex:
        assert all(ex.map(work, range(8)))


def test_ball_contacts_and_walls_match_the_reference(array16, rng):
    cfg = PlantConfig(force_gain=1.0)
    moved = 0
    for _ in range(50):
        plant = SpherePlant(array16, np.zeros((4, 2)), cfg)
        p = rng.uniform(-0.07, 0.07, (4, 2))  # some beyond the walls at 55 mm (centres)
        p[1] = p[0] + rng.normal(0, 0.006, 2)  # often overlapping
        v = rng.normal(0, 0.02, (4, 2))
        ref = copy.deepcopy(plant)
        plant.p, plant.v, ref.p, ref.v = p.copy(), v.copy(), p.copy(), v.copy()
        plant._resolve_contacts()
        ref._resolve_contacts_reference()
        moved += not np.array_equal(ref.p, p)
        assert np.array_equal(plant.p, ref.p) and np.array_equal(plant.v, ref.v)
        a = rng.normal(0, 0.01, (4, 2))
        assert plant._advance_clear(a, 0.04) == ref._advance_clear_reference(a, 0.04)
        assert np.array_equal(plant.p, ref.p) and np.array_equal(plant.v, ref.v)
    assert moved >= 20
    tp = TrianglePlant(array16, np.zeros((3, 3)), TrianglePlantConfig(force_gain=1.0, torque_gain=1.0))
    for _ in range(20):
        q = rng.uniform(-0.08, 0.08, (3, 3))
        v = rng.normal(0, 0.02, (3, 3))
        tr = copy.deepcopy(tp)
        tp.q, tp.v, tr.q, tr.v = q.copy(), v.copy(), q.copy(), v.copy()
        tp._walls(0.06)
        tr._walls_reference(0.06)
        assert np.array_equal(tp.q, tr.q) and np.array_equal(tp.v, tr.v)
