"""The piston model against independent evaluations, closed forms and finite differences."""

import math

import numpy as np
import pytest
from scipy import special

from acouman import field
from acouman.array import AcousticConstants, TransducerArray
from acouman.errors import InputError

from .conftest import TOL_FIELD


def direct_pressure(array: TransducerArray, point, phases) -> complex:
    """Equations 3.1-3.5 transcribed literally, one transducer at a time (normals +z)."""
    c = array.constants
    k = 2 * math.pi * c.frequency / c.speed_of_sound
    total = 0j
    for (tx, ty, tz), phi in zip(array.positions, phases):
        x, y, z = point[0] - tx, point[1] - ty, point[2] - tz
        d = math.sqrt(x * x + y * y + z * z)
        sin_t = math.sqrt(x * x + y * y) / d
        s = k * c.radius * sin_t
        fdir = 1.0 if s == 0 else 2 * special.j1(s) / s
        total += c.P0 * fdir / d * complex(math.cos(k * d + phi), math.sin(k * d + phi))
    return total


def test_model_equals_direct_summation(array16, rng):
    phases = rng.uniform(0, 2 * np.pi, array16.n)
    pts = np.column_stack([rng.uniform(-0.06, 0.06, (5, 2)), rng.uniform(0.03, 0.12, 5)])
    got = field.pressure(array16, pts, phases)
    for p, g in zip(pts, got):
        ref = direct_pressure(array16, p, phases)
        assert abs(g - ref) <= TOL_FIELD["model_vs_direct"] * abs(ref)


def test_single_transducer_on_axis_closed_form():
    a = TransducerArray([[0.0, 0.0, 0.0]])
    for d in (0.02, 0.075, 0.5):
        p = field.pressure(a, [[0, 0, d]], [0.3])[0]
        k = a.constants.wavenumber
        assert p == pytest.approx(5.0 / d * np.exp(1j * (k * d + 0.3)), rel=TOL_FIELD["on_axis_closed_form"])


def test_focus_reaches_sum_of_moduli_and_about_6_9_kpa(array16):
    pt = np.array([[0.0, 0.0, 0.075]])
    phases = field.focus_phases(array16, pt)
    amp = abs(field.pressure(array16, pt, phases)[0])
    bound = np.abs(field.propagators(array16, pt).m).sum()
    assert amp == pytest.approx(bound, rel=TOL_FIELD["focus_sum_of_moduli"])
    assert 6800 < amp < 7000  # peers-and-tools.md: about 6.9 kPa


def _fd_check(array, pt, phases):
    fv = field.field_values(array, pt, phases, order=2)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fp = field.field_values(array, pt + e, phases, order=1)
        fm = field.field_values(array, pt - e, phases, order=1)
        d1 = (fp.p - fm.p) / (2 * h)
        assert np.abs(d1 - fv.dp[:, i]).max() <= TOL_FIELD["fd_first"] * np.abs(fv.dp).max()
        d2 = (fp.dp - fm.dp) / (2 * h)
        assert np.abs(d2 - fv.d2p[:, :, i]).max() <= TOL_FIELD["fd_second"] * np.abs(fv.d2p).max()


@pytest.mark.parametrize("point", [[0.01, -0.02, 0.07], [0.0, 0.0, 0.075], [-0.075, 0.075, 0.03]])
def test_spatial_derivatives_match_finite_differences(array16, rng, point):
    # the second point lies between four transducers; try one on a transducer's axis too
    _fd_check(array16, np.array([point]), rng.uniform(0, 2 * np.pi, array16.n))
    _fd_check(array16, np.array([[0.005, 0.005, 0.06]]), rng.uniform(0, 2 * np.pi, array16.n))


def test_tilted_normals_derivatives_and_rotation_invariance(rng):
    # a curved 5x5 cap of transducers aimed at a common point: normals far from +z
    g = TransducerArray.grid(5, 5, 0.012)
    centre = np.array([0.0, 0.0, 0.08])
    pos = g.positions.copy()
    pos[:, 2] = 0.004 * (pos[:, 0] ** 2 + pos[:, 1] ** 2) / 0.024**2
    nrm = centre - pos
    a = TransducerArray(pos, nrm)
    phases = rng.uniform(0, 2 * np.pi, a.n)
    _fd_check(a, np.array([[0.01, 0.012, 0.07]]), phases)
    # rotate the whole scene: |P| must not change
    th = 0.7
    R = np.array([[1, 0, 0], [0, np.cos(th), -np.sin(th)], [0, np.sin(th), np.cos(th)]])
    b = TransducerArray(pos @ R.T, nrm @ R.T)
    pt = np.array([[0.01, 0.012, 0.07]])
    pa = field.pressure(a, pt, phases)
    pb = field.pressure(b, pt @ R.T, phases)
    assert abs(pa[0] - pb[0]) <= TOL_FIELD["rotation_invariance"] * abs(pa[0])


def test_points_behind_and_disabled_transducers_contribute_nothing(array16):
    m = field.propagators(array16, [[0, 0, -0.05]]).m
    assert np.all(m == 0)
    mask = np.ones(256, bool)
    mask[:128] = False
    m = field.propagators(array16.with_enabled(mask), [[0, 0, 0.075]], order=2)
    assert np.all(m.m[:, :128] == 0) and np.all(m.d2m[:, :, :128] == 0)
    assert np.all(m.m[:, 128:] != 0)


def test_point_on_a_transducer_is_refused(array16):
    with pytest.raises(InputError, match="coincides"):
        field.propagators(array16, [array16.positions[3]])


def test_abs2_derivative_formulas(array16, rng):
    phases = rng.uniform(0, 2 * np.pi, array16.n)
    pt = np.array([[0.012, -0.004, 0.075]])
    fv = field.field_values(array16, pt, phases, order=2)
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        fd = (field.field_values(array16, pt + e, phases, 0).abs2 -
              field.field_values(array16, pt - e, phases, 0).abs2) / (2 * h)
        assert abs(fd[0] - fv.grad_abs2[0, i]) <= TOL_FIELD["fd_first"] * np.abs(fv.grad_abs2).max()
        fd2 = (field.field_values(array16, pt + e, phases, 1).grad_abs2 -
               field.field_values(array16, pt - e, phases, 1).grad_abs2) / (2 * h)
        assert np.abs(fd2[0] - fv.hess_abs2[0, :, i]).max() <= TOL_FIELD["fd_second"] * np.abs(fv.hess_abs2).max()


class TestAppendixB:
    """The real formulas of appendix B against direct complex evaluation."""

    @pytest.fixture
    def setup(self, array16, rng):
        phases = rng.uniform(0, 2 * np.pi, array16.n)
        prop = field.propagators(array16, [[0.01, -0.02, 0.07]], order=1)
        u = np.exp(1j * phases)
        return phases, prop.m[0], prop.dm[0, 0], u

    def test_b5_abs2(self, setup):
        phases, m, _, u = setup
        ref = abs(m @ u) ** 2
        assert field.abs2_appendix_b(m, phases) == pytest.approx(ref, rel=TOL_FIELD["appendix_b"])

    def test_b7_phase_gradient_corrected_sign(self, setup):
        phases, m, _, u = setup
        P = m @ u
        ref = 2 * np.real(np.conj(P) * 1j * m * u)  # d|P|^2/dphi_i
        got = field.grad_phase_abs2_appendix_b(m, phases)
        assert np.abs(got - ref).max() <= TOL_FIELD["appendix_b"] * np.abs(ref).max()

    def test_b14_spatial_derivative(self, setup):
        phases, m, mx, u = setup
        ref = 2 * np.real(np.conj(m @ u) * (mx @ u))
        assert field.dabs2_appendix_b(m, mx, phases) == pytest.approx(ref, rel=TOL_FIELD["appendix_b"])

    def test_b15_phase_gradient_of_spatial_derivative(self, setup):
        phases, m, mx, u = setup
        P, Px = m @ u, mx @ u
        ref = 2 * np.real(np.conj(1j * mx * u) * P + np.conj(Px) * 1j * m * u)
        got = field.grad_phase_dabs2_appendix_b(m, mx, phases)
        assert np.abs(got - ref).max() <= TOL_FIELD["appendix_b"] * np.abs(ref).max()


def test_interpolated_table_error_is_small_and_documented(array16):
    """The thesis's table model: 32 samples in sin(theta); see docs/field-model.md."""
    ka = array16.constants.wavenumber * array16.constants.radius
    x = np.linspace(0, 1, 20001)
    exact = field.directivity(x, ka)[0]
    table = field.DirectivityTable(ka, 32)(x)[0]
    assert np.abs(table - exact).max() < TOL_FIELD["table_directivity"]
    pts = np.array([[0, 0, 0.075], [0.04, 0.04, 0.075], [0.045, -0.03, 0.075]])
    pe = field.propagators(array16, pts).m
    pt = field.propagators(array16, pts, model="table").m
    assert (np.abs(pt - pe) / np.abs(pe)).max() < TOL_FIELD["table_propagator"]
    phi = field.focus_phases(array16, pts[:1])
    fe, ft = abs(pe[0] @ np.exp(1j * phi)), abs(pt[0] @ np.exp(1j * phi))
    assert abs(ft / fe - 1) < TOL_FIELD["table_focus"]
    # and the table really is a different model: a table of 4 samples is visibly worse
    coarse = field.DirectivityTable(ka, 4)(x)[0]
    assert np.abs(coarse - exact).max() > 10 * np.abs(table - exact).max()


def test_directivity_series_and_bessel_branches_agree():
    ka = 3.66
    s = np.array([0.999e-3, 1.001e-3]) / ka  # either side of the series switch
    D, Ds, Dss = field.directivity(s, ka, order=2)
    assert D[0] == pytest.approx(D[1], rel=TOL_FIELD["series_switch"])
    assert Ds[0] == pytest.approx(Ds[1], rel=TOL_FIELD["series_switch"])
    assert Dss[0] == pytest.approx(Dss[1], rel=TOL_FIELD["series_switch_second"])
    assert field.directivity(np.array([0.0]), ka, 2)[0][0] == 1.0


def test_local_maximum_of_a_focus_is_the_focus(array16):
    pt = np.array([0.02, -0.01, 0.075])
    phases = field.focus_phases(array16, pt[None, :])
    m = field.local_maximum(array16, phases, pt + [0.001, 0.0005, 0])
    assert np.linalg.norm(m - pt) < TOL_FIELD["focus_offset_m"]  # the focus of a tilted beam sits within 0.2 mm


def test_constants_change_the_field():
    a = TransducerArray.acouman16(AcousticConstants(P0=10.0))
    b = TransducerArray.acouman16()
    pt = [[0, 0, 0.075]]
    phi = np.zeros(256)
    assert abs(field.pressure(a, pt, phi)[0]) == pytest.approx(2 * abs(field.pressure(b, pt, phi)[0]))
