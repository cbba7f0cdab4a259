"""Assembly into formations (thesis chapter 6): formation geometry, planners, switching rules,
contact and adhesion in the simulated rig, and the `simulate assembly` command."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from acouman.control.assembly import AssemblySupervisor, PlannerConfig, load_formation
from acouman.control.triangles import Triangle
from acouman.errors import ConfigError
from acouman.geometry import outward_normals, separation, separation_axis, touching_edges

from .conftest import TOL_ASSEMBLY, colour_mask, crop, distance_to_curve, near, read_gif, read_png

ROOT = Path(__file__).resolve().parents[1]
FORMATIONS = ROOT / "examples" / "formations"
H, L = 0.035, 0.030
#: m: the most two triangles in contact may overlap (0.1 mm, ContactConfig.max_penetration)
MAX_OVERLAP_M = 1e-4


def test_separation_and_touching_edges_of_two_triangles():
    tri = Triangle()
    a = tri.world_vertices(H / 3, 0.0, 0.0)
    for gap in (0.001, 0.0, -0.0005):
        b = tri.world_vertices(-H / 3 - gap, 0.0, math.pi)
        assert separation(a, b) == pytest.approx(gap, abs=TOL_ASSEMBLY["separation_m"])
    b = tri.world_vertices(-H / 3, 0.0, math.pi)
    t = touching_edges(a, b, 1e-4)
    assert len(t) == 1 and t[0][2] == pytest.approx(L)
    # turned by 5 degrees the edges no longer count as touching (3 degree tolerance)
    assert touching_edges(a, tri.world_vertices(-H / 3, 0.0, math.pi + math.radians(5)), 1e-4) == []
    s, axis = separation_axis(a, tri.world_vertices(-H / 3 + 0.0005, 0.0, math.pi))
    assert s == pytest.approx(-0.0005) and np.allclose(axis, [-1, 0])  # B lies towards -x from A
    n = outward_normals(a)
    assert np.allclose(np.linalg.norm(n, axis=1), 1) and n[0] @ [-1, 0] == pytest.approx(1)


def test_four_triangle_formation_is_derived_from_the_geometry():
    f = load_formation(FORMATIONS / "four-triangles.toml")
    assert f.names == ["centre", "apex", "left", "right"]
    assert [f.inside(i) for i in range(4)] == [True, False, False, False]
    assert f.order[0] == 0 and sorted(f.order) == [0, 1, 2, 3]
    b, h = f.triangle.base, f.triangle.height
    lengths = sorted(c.length for c in f.contacts)
    side = math.hypot(b / 2, h)
    assert lengths == pytest.approx([b, side, side], abs=TOL_ASSEMBLY["formation_lengths_m"])
    assert all(0 in (c.a, c.b) for c in f.contacts)  # every contact is with the centre
    # waiting positions: the goal moved 12 mm away from the centre, perpendicular to the touching edge
    assert np.allclose(f.waiting[1, :2] - f.goals[1, :2], [f.waiting_distance, 0.0])
    for i in (1, 2, 3):
        d = f.waiting[i, :2] - f.goals[i, :2]
        assert np.linalg.norm(d) == pytest.approx(f.waiting_distance)
        assert d @ (f.goals[0, :2] - f.goals[i, :2]) < 0  # away from the centre
        W = f.triangle.world_vertices(*f.waiting[i])
        tol = TOL_ASSEMBLY["waiting_separation_m"]
        assert separation(W, f.vertices(0)) == pytest.approx(f.waiting_distance, abs=tol)


def test_other_shipped_formations():
    two = load_formation(FORMATIONS / "two-triangles.toml")
    assert two.order == [0, 1] and not any(two.inside(i) for i in range(2)) and len(two.contacts) == 1
    three = load_formation(FORMATIONS / "three-triangles.toml")
    assert three.order[0] == 0 and len(three.contacts) == 2  # the centre touches both: it goes first
    square = load_formation(FORMATIONS / "square.toml")  # four right isosceles triangles, apexes at the centre
    assert len(square.contacts) == 4 and all(c.length == pytest.approx(0.015 * 2**0.5) for c in square.contacts)
    hexagon = load_formation(FORMATIONS / "hexagon.toml")  # six equilateral triangles round the centre
    assert len(hexagon.contacts) == 6 and all(c.length == pytest.approx(0.020, abs=1e-6) for c in hexagon.contacts)
    for f in (square, hexagon):  # each touches its two neighbours, and each waits outside the others
        assert sorted(sum(([c.a, c.b] for c in f.contacts), [])) == sorted(2 * list(range(f.n)))
        assert np.all(np.linalg.norm(f.waiting[:, :2], axis=1) > np.linalg.norm(f.goals[:, :2], axis=1))


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "f.toml"
    p.write_text(text)
    return p


GOOD = """name = "t"
[[goal]]
x = 0.0116667
y = 0.0
theta_deg = 0
[[goal]]
x = -0.0116667
y = 0.0
theta_deg = 180
"""


@pytest.mark.parametrize("text, message", [
    (GOOD.replace("x = -0.0116667", "x = -0.0080000"), "overlap by"),
    (GOOD.replace('name = "t"', 'name = "t"\ncolour = "red"'), "unknown key(s) colour"),
    (GOOD.replace("theta_deg = 180", "theta_deg = 180\nspin = 1"), "goal 2: unknown key(s) spin"),
    (GOOD.replace("x = 0.0116667", "x = 0.0400000"), "unreachable"),
    (GOOD.replace("theta_deg = 180", "theta_deg = 180\ntheta = 3.14"), "exactly one of theta"),
    (GOOD.replace("y = 0.0\ntheta_deg = 0", "y = \"up\"\ntheta_deg = 0"), "must be a finite number"),
    ('name = "t"\n', "no [[goal]]"),
    (GOOD.replace('name = "t"', 'name = "t"\nwaiting_distance = 0.03'), "waiting position"),
    ("[[goal]\nx=1", "not valid TOML"),
])
def test_bad_formation_files_name_the_problem(tmp_path, text, message):
    with pytest.raises(ConfigError) as e:
        load_formation(_write(tmp_path, text))
    assert message in str(e.value) and "\n" not in str(e.value)


def test_planner_follows_6_1_to_6_3(tmp_path):
    f = load_formation(_write(tmp_path, GOOD))
    cfg = PlannerConfig(cv=0.5, ca=0.1, cr=0.0, max_speed=10.0, goal_repulsion=0.0, staging_distance=0.0)
    sup = AssemblySupervisor(f, cfg, assign="file")
    x = np.array([[0.0, -0.03, 0.0], [-0.03, 0.03, math.pi]])
    ref = sup.plan(0.0, x)
    targets = np.array([f.goals[0], f.waiting[1]])
    v1 = 0.1 * (targets[:, :2] - x[:, :2])
    assert np.allclose(ref[:, :2], x[:, :2] + v1)  # (6.2) with v(0) = 0
    assert np.allclose(ref[:, 2], targets[:, 2])
    x2 = x.copy()
    x2[:, :2] += 0.002
    ref2 = sup.plan(0.04, x2)
    v2 = 0.5 * v1 + 0.1 * (targets[:, :2] - x2[:, :2])
    assert np.allclose(ref2[:, :2], x2[:, :2] + v2)
    assert np.allclose(sup.reference.velocity(0.04)[:, :2], v2 / 0.04)


def test_centroid_repulsion_is_the_thesis_term(tmp_path):
    f = load_formation(_write(tmp_path, GOOD))
    cfg = PlannerConfig(cv=0.5, ca=0.1, cr=3e-7, max_speed=10.0, repulsion="centroids", staging_distance=0.0,
                        swirl=0.0)
    sup = AssemblySupervisor(f, cfg, assign="file")
    x = np.array([[0.02, -0.03, 0.0], [-0.03, 0.03, math.pi]])
    ref = sup.plan(0.0, x)
    d = x[1, :2] - x[0, :2]
    v = 0.1 * (f.waiting[1, :2] - x[1, :2]) + 3e-7 * d / np.linalg.norm(d) ** 3
    assert np.allclose(ref[1, :2], x[1, :2] + v)  # (6.1): the waiting object is pushed away
    assert np.allclose(ref[0, :2], x[0, :2] + 0.1 * (f.goals[0, :2] - x[0, :2]))  # (6.3): no repulsion


def test_outline_repulsion_acts_only_within_its_range(tmp_path):
    f = load_formation(_write(tmp_path, GOOD))
    sup = AssemblySupervisor(f, PlannerConfig(), assign="file")
    a = np.array([0.0, 0.0, 0.0])
    near = np.array([-H * 2 / 3 - 0.005, 0.0, math.pi])  # 5 mm gap
    far = np.array([-H * 2 / 3 - 0.020, 0.0, math.pi])
    r = sup._repulsion(a, near, 0.015)
    assert r[0] > 0 and abs(r[1]) < TOL_ASSEMBLY["symmetric"]
    assert np.allclose(sup._repulsion(a, far, 0.015), 0.0)


def test_staging_until_the_first_is_placed():
    """staging_distance: the others wait 20 mm out (less where the area ends) until the object
    they wait for is at its goal, then head for the waiting positions."""
    f = load_formation(FORMATIONS / "four-triangles.toml")
    sup = AssemblySupervisor(f, PlannerConfig(staging_distance=0.020), assign="file")
    centre, outer = f.order[0], f.order[1:]
    d = np.linalg.norm(sup.staging[outer, :2] - f.goals[outer, :2], axis=1)
    assert np.all(d <= 0.020 + TOL_ASSEMBLY["staging_roundoff_m"]) and np.all(d > f.waiting_distance)
    assert max(np.abs(f.triangle.world_vertices(*sup.staging[i])).max() for i in outer) <= f.half_width
    est = sup.staging.copy()
    est[centre] = f.goals[centre] + [0.01, 0.0, 0.0]
    sup.plan(0.0, est)
    assert all(np.allclose(sup.target(i), sup.staging[i]) for i in outer)
    est[centre] = f.goals[centre]
    for k in range(4):
        sup.plan(0.04 * (k + 1), est)
    assert all(np.allclose(sup.target(i), f.waiting[i]) for i in outer)
    assert sup.phase[outer].sum() == 0  # released, but not yet at the waiting positions
    unstaged = AssemblySupervisor(f, PlannerConfig(staging_distance=0.0), assign="file")
    assert np.allclose(unstaged.staging, f.waiting)
    with pytest.raises(ConfigError, match="staging_distance"):
        PlannerConfig(staging_distance=0.2)


def test_swirl_goes_round_instead_of_stopping(tmp_path):
    """An object whose target lies straight behind another: repulsion and attraction cancel
    along the line; swirl adds a way round, to one side, and never a pull towards the other."""
    f = load_formation(_write(tmp_path, GOOD))
    x = np.array([[0.0, 0.0, 0.0], [f.waiting[1, 0] + 0.06, f.waiting[1, 1], f.waiting[1, 2]]])
    x[0, :2] = (x[1, :2] + f.waiting[1, :2]) / 2  # the other object between it and its target
    x[0, 2] = f.goals[0, 2]
    refs = {}
    for swirl in (0.0, 1.0):
        cfg = PlannerConfig(swirl=swirl, staging_distance=0.0, repulsion_range=0.03, cr=4e-7)
        sup = AssemblySupervisor(f, cfg, assign="file")
        refs[swirl] = sup.plan(0.0, x)[1, :2] - x[1, :2]
    way = (f.waiting[1, :2] - x[1, :2]) / np.linalg.norm(f.waiting[1, :2] - x[1, :2])
    across = np.array([-way[1], way[0]])
    # no sideways motion: the field's local minimum lies ahead
    assert abs(refs[0.0] @ across) < TOL_ASSEMBLY["no_sideways"]
    assert abs(refs[1.0] @ across) > 1e-4
    with pytest.raises(ConfigError, match="swirl"):
        PlannerConfig(swirl=-1)


def test_switching_rules(tmp_path):
    f = load_formation(FORMATIONS / "four-triangles.toml")
    sup = AssemblySupervisor(f, PlannerConfig(dwell=3, wait_for="all"), assign="file")
    first, second = f.order[0], f.order[1]
    est = f.waiting.copy()
    est[first] = f.goals[first] + [0.0, 0.01, 0.0]  # the first is not yet at its goal
    for k in range(6):
        sup.plan(0.04 * k, est)
    # rule 1: only the first heads for its goal; rule 2: the second waits for the first
    assert sup.phase.tolist() == [1 if i == first else 0 for i in range(4)]
    est[first] = f.goals[first]
    for k in range(2):
        sup.plan(0.3 + 0.04 * k, est)
    assert sup.phase[second] == 0  # the first must stay at its goal for `dwell` periods
    sup.plan(0.4, est)
    sup.plan(0.44, est)
    assert sup.phase[second] == 1 and sup.phase.sum() == 2  # the third waits for the second
    ref = sup.plan(0.48, est)
    assert np.allclose(ref[second, 2], f.goals[second, 2])


def test_rule_2_waits_for_the_neighbours_only():
    """wait_for="neighbours": the outer triangles touch only the centre, so all three leave
    their waiting positions once the centre is at its goal; with "all" they queue."""
    f = load_formation(FORMATIONS / "four-triangles.toml")
    centre = f.order[0]
    for wait_for, switched in (("neighbours", 4), ("all", 2)):
        sup = AssemblySupervisor(f, PlannerConfig(dwell=3, wait_for=wait_for), assign="file")
        assert all(sup.predecessors(i) == [centre] for i in f.order[1:]) == (wait_for == "neighbours")
        est = f.waiting.copy()
        est[centre] = f.goals[centre]
        for k in range(5):
            sup.plan(0.04 * k, est)
        assert sup.phase.sum() == switched
    with pytest.raises(ConfigError, match="wait_for"):
        PlannerConfig(wait_for="some")


def test_nearest_assignment_gives_each_goal_the_closest_triangle(tmp_path):
    f = load_formation(_write(tmp_path, GOOD))
    sup = AssemblySupervisor(f, PlannerConfig())
    est = np.array([f.waiting[1] + [0.001, 0, 0], f.goals[0] + [0.002, 0, 0]])  # listed the other way round
    sup.plan(0.0, est)
    assert sup.slot.tolist() == [1, 0] and np.allclose(sup.goals_of_objects(), f.goals[[1, 0]])


def _integrate(contacts, q, steps, push=np.zeros(3)):
    v = np.zeros_like(q)
    d = np.array([0.814, 0.814, 1.16])
    h = 0.002
    e = np.exp(-d * h)
    worst = 0.0
    tri = Triangle()
    for k in range(steps):
        if k % 20 == 0:
            contacts.update_bonds(q)
        a = contacts.accelerations(q, v)
        a[0] += push
        v = v * e + a * (1 - e) / d
        q = q + v * h
        contacts.project(q, v)
        worst = max(worst, -separation(tri.world_vertices(*q[0]), tri.world_vertices(*q[1])))
    return q, worst


def test_contact_keeps_triangles_apart_and_adhesion_holds_them():
    from acouman.simrig.contact import TriangleContacts

    c = TriangleContacts(Triangle().vertices)
    # pushed against a free neighbour: no overlap beyond 0.1 mm, and they weld when flush
    q0 = np.array([[H / 3 + 0.003, 0.0, 0.0], [-H / 3, 0.0, math.pi]])
    q, worst = _integrate(c, q0.copy(), 1500, push=np.array([-0.02, 0.0, 0.0]))
    assert worst < MAX_OVERLAP_M and (0, 1) in c.bonds
    rel0 = q[0] - q[1]
    # the weld holds against a pull of 0.02 m/s^2 (close to the most a focus gives): they move together
    q2, _ = _integrate(c, q.copy(), 1500, push=np.array([0.02, 0.0, 0.0]))
    assert q2[1, 0] - q[1, 0] > 0.005  # the neighbour was dragged along
    rel = q2[0] - q2[1]
    assert np.linalg.norm(rel[:2]) == pytest.approx(np.linalg.norm(rel0[:2]), abs=TOL_ASSEMBLY["weld_drift_m"])
    assert c.broken == 0
    # without adhesion the same pull separates them
    from acouman.simrig.contact import ContactConfig

    free = TriangleContacts(Triangle().vertices, ContactConfig(adhesion=0.0, bond_stiffness=0.0))
    q3, _ = _integrate(free, q.copy(), 1500, push=np.array([0.02, 0.0, 0.0]))
    assert separation(Triangle().world_vertices(*q3[0]), Triangle().world_vertices(*q3[1])) > 0.005


@pytest.mark.parametrize("reference", [False, True])
def test_bond_forces_exert_no_net_torque_on_a_slid_compressed_pair(reference):
    """A bonded pair whose edges slid along each other and are pressed together: the bond's
    forces are internal, so the pair's total force and angular momentum change are zero. With
    the forces applied at each triangle's own anchor the pair felt a couple (slide x normal
    force), and a bonded hexagon spun at 7 degrees per second."""
    from acouman.simrig.contact import TriangleContacts

    tri = Triangle()
    c = TriangleContacts(tri.vertices)
    q = np.array([[H / 3, 0.0, 0.0], [-H / 3, 0.0, math.pi]])  # base to base, flush
    c.update_bonds(q)
    assert (0, 1) in c.bonds
    q = q + np.array([[-5e-6, 0.0012, 0.0], [0.0, 0.0, 0.0]])  # slid 1.2 mm, pressed 5 um together
    v = np.array([[0.0, 0.001, 0.02], [0.0, -0.0005, -0.01]])
    a = np.zeros((2, 3))
    (c._bond_accelerations_reference if reference else c._bond_accelerations)(q, v, a)
    assert np.abs(a[:, :2]).max() > 1e-3  # the springs and dampers act
    assert np.allclose(a[0, :2], -a[1, :2], atol=1e-15)
    moment = float(np.sum(q[:, 0] * a[:, 1] - q[:, 1] * a[:, 0]) + c.rho2 * a[:, 2].sum())  # about the origin
    scale = float(np.abs(a[:, :2]).max() * H)
    assert abs(moment) < 1e-12 * scale


def test_capillary_attraction_aligns_facing_edges():
    from acouman.simrig.contact import TriangleContacts

    c = TriangleContacts(Triangle().vertices)
    q0 = np.array([[H / 3 + 0.0007, 0.0, 0.04], [-H / 3, 0.0, math.pi]])  # 2.3 degrees off, a corner 0.1 mm away
    q, worst = _integrate(c, q0, 2000)
    rel = (q[0, 2] - q[1, 2]) % (2 * math.pi)
    assert abs(rel - math.pi) < math.radians(TOL_ASSEMBLY["capillary_alignment_deg"])
    assert worst < MAX_OVERLAP_M and c.bonds


def _cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "acouman.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


#: what pip writes as the ``acouman`` console script (``[project.scripts]``)
CONSOLE_SCRIPT = """import re
import sys
from acouman.cli import main
if __name__ == '__main__':
    sys.argv[0] = re.sub(r'(-script\\.pyw|\\.exe)?$', '', sys.argv[0])
    sys.exit(main())
"""


def _script(tmp_path, *args, timeout=300):
    """``acouman ARGS`` through a console script as pip makes it: run from another folder, its
    own folder first on sys.path; this checkout imported (PYTHONPATH), not an installed one."""
    import os

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir(exist_ok=True)
    (bin_dir / "acouman").write_text(CONSOLE_SCRIPT)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    return subprocess.run([sys.executable, str(bin_dir / "acouman"), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=tmp_path, env=env, check=False)


TWO = ("simulate", "assembly", "--formation", str(FORMATIONS / "two-triangles.toml"), "--seed", "2")


@pytest.mark.slow
def test_two_triangles_assemble_on_the_simulated_rig(tmp_path):
    # One seeded case end to end; the success rate over seeds is a benchmark (acouman bench
    # assembly). The run is the benchmark's length, with idealised edges: through the emulated
    # boards a period that a loaded machine does not get acknowledged in time is a failed
    # period, and the run goes on from other phases. When this seed closes moves with
    # rounding-level changes: 34.6 s with this code (4.8 degrees off at the end, of the 5
    # allowed), 22.4 s and 31.8 s with earlier forms of the generated propagators. On the numpy shaping path,
    # whose phases part from the compiled path's in the last bits and flip whole degrees from
    # the eighth period on, it does not close within 35 s (6.6 degrees at the end): hence the
    # check of the backend first.
    r = _cli(*TWO, "--duration", "35", "--generators", "direct", "--json", "--out", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["package"] == str(ROOT / "acouman") and s["where"] == "simulated rig"
    assert set(s["shaping"]["backends"]) == {"c"} and not s["shaping"]["notes"], s["shaping"]
    for key in ("assembled", "time_s", "pose_errors_mm", "orientation_errors_deg", "order"):
        assert key in s
    assert s["order"] == ["east", "west"]
    assert s["assembled"] and s["time_s"] < 35
    assert max(s["pose_errors_mm"]) <= 1.5 and max(s["orientation_errors_deg"]) <= 5
    assert s["max_overlap_mm"] < 0.2 and s["max_commanded_amplitude_pa"] <= 2500
    from acouman.runtime.log import load_log

    a, cfg = load_log(s["log"])
    assert a["true"].shape == (875, 2, 3) and cfg["formation"]["order"] == ["east", "west"]
    assert np.isfinite(a["slot"][-1]).all() and sorted(a["slot"][-1].tolist()) == [0, 1]


#: logged per period, but wall-clock times
_TIMES = ("compute_s", "stage_s", "late_s")


@pytest.mark.slow
def test_a_seeded_run_is_the_same_through_the_script_and_python_m(tmp_path):
    """With idealised edges a seed's run is a function of the seed and the code: the console
    script and ``python -m acouman.cli``, each in a process of its own, log the same bits in
    every period, with the same compiled library, and end the same."""
    from acouman.runtime.log import load_log

    args = (*TWO, "--duration", "35", "--generators", "direct", "--json", "--out")
    runs = [_cli(*args, str(tmp_path / "m")), _script(tmp_path, *args, str(tmp_path / "script"))]
    for r in runs:
        assert r.returncode == 0, r.stderr
    m, sc = (json.loads(r.stdout) for r in runs)
    assert m["package"] == sc["package"] == str(ROOT / "acouman")
    assert m["shaping"] == sc["shaping"] and m["shaping"]["library"]
    a, _ = load_log(m["log"])
    b, _ = load_log(sc["log"])
    assert a.keys() == b.keys() and len(a["t"]) == 875
    for key in a:
        if key not in _TIMES:
            assert np.array_equal(a[key], b[key], equal_nan=a[key].dtype.kind == "f"), key
    keys = ("assembled", "time_s", "pose_errors_mm", "orientation_errors_deg", "switched_at_s", "plant_field",
            "geometry_backend")
    assert [m[k] for k in keys] == [sc[k] for k in keys] and m["geometry_backend"] == "c"


def test_a_failed_period_is_said_in_the_summary_and_the_text(tmp_path, capsys, monkeypatch):
    """A period the boards did not acknowledge (the plant keeps the previous phases, as behind
    the emulated boards on a loaded machine): counted, its time in the summary, and a line in
    the text output that says the run can differ from another of its seed from there."""
    from acouman.cli import main
    from acouman.runtime.log import load_log
    from acouman.simrig.edges import DirectEdges

    calls = []
    apply = DirectEdges.apply

    def tenth_fails(self, phases_deg, duties):
        calls.append(1)
        return False if len(calls) == 10 else apply(self, phases_deg, duties)

    monkeypatch.setattr(DirectEdges, "apply", tenth_fails)
    run = tmp_path / "run"
    assert main([*TWO, "--duration", "1", "--generators", "direct", "--out", str(run)]) == 0
    out = capsys.readouterr().out
    a, _ = load_log(run / "log.npz")
    s = json.loads((run / "summary.json").read_text())
    assert np.flatnonzero(~a["generator_ok"]).tolist() == [9]
    assert s["failed_periods"] == 1 and s["first_failed_period_s"] == a["t"][9]
    assert f"1 failed period(s), the first at t = {a['t'][9]:.2f} s" in out and "can differ" in out


@pytest.mark.slow
def test_cli_assembly_plot_and_bad_file(tmp_path, capsys, saved_figures):
    from acouman.cli import main
    from acouman.figures.runs import _COLORS
    from acouman.runtime.log import load_log

    run = tmp_path / "run"
    code = main(["simulate", "assembly", "--formation", str(FORMATIONS / "four-triangles.toml"), "--duration", "1",
                 "--plot", "--out", str(run)])
    assert code == 0 and "NOT assembled" in capsys.readouterr().out
    a, _ = load_log(run / "log.npz")
    t, mm = a["t"], 1e3
    slot = a["slot"][-1]
    obj = np.argsort(slot) if np.all(slot >= 0) else np.arange(len(slot))  # the object at goal i has colour i
    # assembly.png: in the x(t) and y(t) panels each colour lies on its object's true or
    # measured coordinate (or on the dotted line where it was switched to its goal), and its
    # true y is drawn where the log says
    fig = saved_figures.to(run / "assembly.png")
    img = read_png(run / "assembly.png")
    for j, ax in enumerate(fig.axes[:2]):
        for i, o in enumerate(obj):
            ink = crop(colour_mask(img, _COLORS[i]), fig.box(ax), fig.legend_box(ax))
            curves = [fig.to_pixels(ax, t, a[key][:, o, j] * mm) for key in ("true", "measured")]
            switched = np.flatnonzero(np.diff(a["stage"][:, o]) > 0) + 1
            curves += [fig.to_pixels(ax, [t[k]] * 2, ax.get_ylim()) for k in switched]
            d = np.min([distance_to_curve(ink.shape, *c) for c in curves], axis=0)
            assert ink.sum() > 100 and (d[ink] <= 2).mean() > 0.95, f"{ax.get_ylabel()}, goal {i}"
            if j == 1:
                assert near(ink, *curves[0], 2).mean() > 0.5, f"{ax.get_ylabel()}, goal {i}"
    # assembly.gif: one frame per 10 periods; where the log has foci, the field is brightest there
    frames = read_gif(run / "assembly.gif")
    assert len(frames) == len(range(0, len(t), 10)) == 3
    anim, = saved_figures.animations()
    ax = anim.axes[0]
    c0, r0, c1, r1 = anim.box(ax)
    lit = 0
    for k, frame in zip(range(0, len(t), 10), frames):
        brightness = frame.mean(axis=2)
        p = a["points"][k]
        p = p[np.isfinite(p[:, 0])]
        for c, r in zip(*anim.to_pixels(ax, p[:, 0] * mm, p[:, 1] * mm)):
            spot = brightness[int(r) - 3:int(r) + 4, int(c) - 3:int(c) + 4].mean()
            assert spot > np.percentile(brightness[r0:r1, c0:c1], 99), f"frame at period {k}"
            lit += 1
    assert lit >= 4
    bad = _write(tmp_path, GOOD.replace("x = -0.0116667", "x = -0.0080000"))
    r = _cli("simulate", "assembly", "--formation", str(bad), "--json")
    assert r.returncode != 0 and "overlap" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = _cli("simulate", "assembly", "--formation", str(tmp_path / "missing.toml"))
    assert r.returncode != 0 and "does not exist" in r.stderr
    r = _cli("simulate", "assembly", "--formation", str(FORMATIONS / "four-triangles.toml"), "--swirl", "-1")
    assert r.returncode == 2 and r.stderr.strip() == "acouman: error: swirl must be non-negative, got -1.0"


@pytest.mark.parametrize("angle", [0.0, 0.5, 1.0, 2.0])
def test_a_fast_impact_leaves_almost_no_overlap(angle):
    from acouman.simrig.contact import TriangleContacts

    tri = Triangle()
    c = TriangleContacts(tri.vertices)
    q = np.array([[H * 2 / 3 + 0.004, 0.0, angle], [-H / 3, 0.0, math.pi]])
    v = np.array([[-0.03, 0.0, 0.0], [0.0, 0.0, 0.0]])  # 30 mm/s, the planner's top speed
    d = np.array([0.814, 0.814, 1.16])
    e = np.exp(-d * 0.002)
    worst = 0.0
    for k in range(500):
        if k % 20 == 0:
            c.update_bonds(q)
        a = c.accelerations(q, v)
        v = v * e + a * (1 - e) / d
        q = q + v * 0.002
        c.project(q, v)
        worst = max(worst, -separation(tri.world_vertices(*q[0]), tri.world_vertices(*q[1])))
    assert worst < 0.15e-3  # the projection keeps it near max_penetration (0.1 mm)


def test_orientation_weight_can_be_scaled_per_planner():
    """MPCPlanner.scale_orientation_weight: relative to the weights it was made with, for the
    numpy cost (the weights) and the compiled one (its Q_r scale input) alike."""
    from acouman.control.planar import MPCPlanner
    from acouman.problems.mpc import MPC_WEIGHTS

    p = MPCPlanner(weights=MPC_WEIGHTS, backend="numpy")
    p.scale_orientation_weight(0.3)
    assert np.allclose(p.weights.Qr, 0.3 * MPC_WEIGHTS.Qr) and np.allclose(p.weights.Qt, MPC_WEIGHTS.Qt)
    p.scale_orientation_weight(1.0)
    assert np.allclose(p.weights.Qr, MPC_WEIGHTS.Qr) and p.qr_scale == pytest.approx(1.0)
    with pytest.raises(ConfigError):
        p.scale_orientation_weight(0.0)
    from acouman.experiments.tasks import AssemblyRunConfig

    with pytest.raises(ConfigError, match="qr_scale_assembled"):
        AssemblyRunConfig(qr_scale_assembled=-1.0)


def _bench_result(formation: str, times: list, deadline: float = 30.0) -> dict:
    runs = [{"seed": 1000 + i, "assembled": t is not None, "time_s": t} for i, t in enumerate(times)]
    return {"benchmark": "assembly", "settings": {"formation": formation, "deadline": deadline, "duration": 40.0},
            "runs": runs}


def test_the_assembly_times_figure_counts_the_seeds_within_each_deadline(tmp_path):
    from acouman.figures.runs import plot_assembly_times

    res = [_bench_result("examples/formations/four-triangles.toml", [12.0, 18.5, 31.0, None]),
           _bench_result("examples/formations/hexagon.toml", [None, None, 55.0], deadline=60.0)]
    out = tmp_path / "times.png"
    s = plot_assembly_times(res, out)
    assert out.stat().st_size > 10_000
    four, hexa = s["four-triangles, seeds 1000-1003"], s["hexagon, seeds 1000-1002"]
    assert (four["within_deadline"], four["runs"], four["median_s"]) == (2, 4, 15.25)
    assert (hexa["within_deadline"], hexa["share"], hexa["median_s"]) == (1, 1 / 3, 55.0)


def test_the_assembly_times_figure_refuses_a_file_that_is_not_a_benchmark(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text('{"benchmark": "spheres", "runs": []}')
    r = _cli("figure", "assembly-times", str(bad), "--out", str(tmp_path / "f.png"))
    assert r.returncode == 2 and "bench assembly" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    ok = tmp_path / "ok.json"
    ok.write_text(json.dumps(_bench_result("two-triangles.toml", [20.0, None])))
    r = _cli("figure", "assembly-times", str(ok), "--out", str(tmp_path / "f.png"))
    assert r.returncode == 0 and "1 of 2 within 30 s, median 20.0 s" in r.stdout


def test_turn_first_holds_the_position_while_far_from_the_orientation():
    """turn_first: an object far from its target orientation and clear to turn is attracted
    to where its turn began, not to its target; within the angle it heads for the target."""
    f = load_formation(FORMATIONS / "four-triangles.toml")
    centre = f.order[0]
    est = f.waiting.copy()
    est[centre] = f.goals[centre] + [0.0, 0.065, 0.0]  # well clear of the others' waiting positions
    cfg = PlannerConfig(turn_first=math.radians(45.0), staging_distance=0.0)
    for turn, spins in ((math.radians(90.0), True), (math.radians(30.0), False)):
        sup = AssemblySupervisor(f, cfg, assign="file")
        e = est.copy()
        e[centre, 2] = f.goals[centre, 2] + turn
        ref = sup.plan(0.0, e)
        assert bool(sup.spinning_objects()[centre]) == spins
        step = ref[centre, :2] - e[centre, :2]
        if spins:  # the position reference stays where it is, the orientation reference is the goal's
            assert np.allclose(step, 0.0) and np.allclose(ref[centre, 2], f.goals[centre, 2])
            e[centre, :2] += [0.001, 0.0]  # pushed off: drawn back to where the turn began
            ref = sup.plan(0.04, e)
            assert ref[centre, 0] < e[centre, 0]
        else:
            assert step @ (f.goals[centre, :2] - e[centre, :2]) > 0
    off = AssemblySupervisor(f, PlannerConfig(turn_first=0.0, staging_distance=0.0), assign="file")
    e = est.copy()
    e[centre, 2] += math.radians(90.0)
    off.plan(0.0, e)
    assert not off.spinning_objects().any()
    for bad in (-0.1, math.pi, float("nan")):
        with pytest.raises(ConfigError, match="turn_first"):
            PlannerConfig(turn_first=bad)


def test_orientation_weight_per_phase_and_no_focus_without_a_reference():
    """AssemblyController: Q_r x qr_scale_turning for a triangle turning in place, x
    qr_scale_assembled for all once closed; a triangle the supervisor has not planned yet (NaN
    reference) gets no focus and its estimate stays finite."""
    from acouman.control.assembler import AssemblyController
    from acouman.control.planar import TriangleControllerConfig

    f = load_formation(FORMATIONS / "four-triangles.toml")
    cfg = TriangleControllerConfig(qr_scale=33.0, mpc_backend="numpy", particles=2, iterations=1)
    ctrl = AssemblyController(f, cfg, PlannerConfig(turn_first=math.radians(45.0)), assign="file",
                              qr_scale_assembled=1.0, qr_scale_turning=100.0)
    centre = f.order[0]
    sup = ctrl.supervisor
    est = f.goals.copy()
    est[centre, 2] += math.radians(90.0)
    for i in f.order[1:]:
        est[i] = sup.staging[i]
    sup.plan(0.0, est)
    factor = ctrl.orientation_factors()
    assert factor[centre] == pytest.approx(100.0 / 33.0)
    assert np.allclose(np.delete(factor, centre), 1.0)
    sup.count_g[:] = sup.config.dwell  # closed
    assert np.allclose(ctrl.orientation_factors(), 1.0 / 33.0)
    with pytest.raises(ConfigError, match="qr_scale_turning"):
        AssemblyController(f, cfg, PlannerConfig(), qr_scale_turning=0.0)
    from acouman.experiments.tasks import AssemblyRunConfig

    with pytest.raises(ConfigError, match="qr_scale_turning"):
        AssemblyRunConfig(qr_scale_turning=-1.0)
    # one triangle seen, the others not yet: the supervisor plans nothing, nobody gets a focus
    fresh = AssemblyController(f, cfg, PlannerConfig(), assign="file")
    seen = np.full((f.n, 3), np.nan)
    seen[0] = [0.02, 0.02, 0.0]
    for k in range(4):
        targets = fresh.step(seen, 0.04 * k)
        assert len(targets.objects) == 0
    assert np.isfinite(fresh.estimate[0]).all()
    assert np.isfinite(fresh.triangles._last_u).all()


def _crowded_poses(f, rng, spread=0.012):
    """Poses near the goals and waiting positions, many pairs within reach of each other and
    some overlapping, one lost now and then."""
    base = np.where(rng.random(f.n)[:, None] < 0.5, f.goals, f.waiting)
    est = base + np.column_stack([rng.normal(0, spread, (f.n, 2)), rng.normal(0, 0.6, f.n)])
    if rng.random() < 0.2:
        est[rng.integers(f.n)] = np.nan
    return est


@pytest.mark.parametrize("name", ["four-triangles", "hexagon", "two-triangles"])
@pytest.mark.parametrize("cfg", [
    PlannerConfig(),
    PlannerConfig(repulsion="centroids"),
    PlannerConfig(turn_first=math.radians(45.0), goal_repulsion=0.0),
    PlannerConfig(swirl=0.0, turn_when_clear=False),
    PlannerConfig(cr=0.0),
    PlannerConfig(turn_priority=True, rotational_symmetry=True, wait_for="first"),
    PlannerConfig(yield_margin=0.0),
    PlannerConfig(yield_slow=True),
], ids=["defaults", "centroids", "turn-first", "no-swirl", "no-repulsion", "priority-symmetry-first", "no-yield",
        "yield-slow"])
def test_the_planners_pair_terms_at_once_match_the_pair_by_pair_reference(name, cfg):
    """plan (every pair's repulsion and clearance at once, every object moved at once) and
    plan_reference (pair by pair, object by object) give the same references, bit for bit,
    and the same phases and turns, period after period, through crowded and overlapping poses
    that move as the references say."""
    f = load_formation(FORMATIONS / f"{name}.toml")
    rng = np.random.default_rng(31)
    fast, ref = AssemblySupervisor(f, cfg), AssemblySupervisor(f, cfg)
    est = _crowded_poses(f, rng)
    est[np.isnan(est)] = 0.0  # all seen at the assignment
    repelled = 0
    for k in range(160):
        a, b = fast.plan(0.04 * k, est), ref.plan_reference(0.04 * k, est)
        assert np.array_equal(a, b, equal_nan=True)  # bit for bit
        assert np.array_equal(fast.phase, ref.phase) and np.array_equal(fast.spinning, ref.spinning)
        assert fast.switched_at == ref.switched_at and fast.attached == ref.attached
        assert np.array_equal(fast.count_w, ref.count_w) and np.array_equal(fast.count_g, ref.count_g)
        if cfg.cr > 0:
            known = np.isfinite(est[fast.obj]).all(axis=1)
            rep, _ = fast._pair_terms(est[fast.obj], known, np.zeros(f.n, bool), np.array(
                [fast.target(i) for i in range(f.n)]))
            repelled += int(rep.any(axis=2).sum())
        # the poses move halfway to the references, or jump to a new crowd now and then
        step = np.where(np.isfinite(a), a, est)
        est = _crowded_poses(f, rng) if k % 20 == 19 else est + 0.5 * (step - est)
    if cfg.cr > 0:
        assert repelled >= 10 * (f.n - 1)  # the comparison went through many repelled pairs


def test_the_planners_reach_and_attachment_tests_at_once_match_the_per_object_ones():
    """_near_all and _attached_all against _near and _attached, on poses placed at the
    formation's relative poses with errors on both sides of the tolerances."""
    f = load_formation(FORMATIONS / "four-triangles.toml")
    c = PlannerConfig()
    rng = np.random.default_rng(8)
    hits = {"near": 0, "attached": 0}
    for trial in range(300):
        sup = AssemblySupervisor(f, c, assign="file")
        moved = trial % 2  # half at the goals themselves, half moved as a body
        shift = np.r_[rng.uniform(-0.02, 0.02, 2) * moved, 0.0]
        turn = rng.uniform(-np.pi, np.pi) * moved
        R = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
        est = f.goals.copy()
        est[:, :2] = f.goals[:, :2] @ R.T + shift[:2]  # the formation moved and turned as a body
        est[:, 2] += turn
        scale = rng.choice([0.5, 1.0, 2.0])
        est[:, :2] += rng.normal(0, scale * c.reach_position / 2, (f.n, 2))
        est[:, 2] += rng.normal(0, scale * c.reach_orientation / 2, f.n)
        if trial % 7 == 0:
            est[rng.integers(f.n)] = np.nan
        sup.phase[:] = rng.integers(0, 2, f.n)
        near = sup._near_all(est, f.goals, c.reach_position)
        assert list(near) == [sup._near(est[i], f.goals[i], c.reach_position) for i in range(f.n)]
        stuck = sup._attached_all(est)
        for i in range(f.n):
            if np.isfinite(est[i]).all():
                mine = bool((stuck[i] & (sup.phase == sup.GOAL)).any())
                assert mine == sup._attached(i, est)
                hits["attached"] += mine
        hits["near"] += int(near.sum())
    assert hits["attached"] > 100 and hits["near"] > 20  # both outcomes were tested


@pytest.mark.parametrize("cfg", [
    PlannerConfig(),
    PlannerConfig(repulsion="centroids"),
    PlannerConfig(turn_first=math.radians(45.0), goal_repulsion=0.0),
    PlannerConfig(swirl=0.0),
    PlannerConfig(cr=0.0),
    PlannerConfig(turn_priority=True, rotational_symmetry=True, wait_for="first"),
], ids=["defaults", "centroids", "turn-first", "no-swirl", "no-repulsion", "priority-symmetry-first"])
def test_the_compiled_pair_terms_equal_the_numpy_reference(cfg):
    """acouman_pair_terms (planner.c) against _pair_terms_numpy, bit for bit (the centroids'
    d^3 to the last bit or so: C's pow and numpy's power), on crowded poses with every mix of
    turning, waiting and lost objects."""
    rng = np.random.default_rng(77)
    repelled = 0
    for name in ("four-triangles", "hexagon"):
        f = load_formation(FORMATIONS / f"{name}.toml")
        sup = AssemblySupervisor(f, cfg, assign="file", geometry_backend="c")
        assert sup.geometry_backend == "c"
        for _ in range(150):
            est = _crowded_poses(f, rng)
            known = np.isfinite(est).all(axis=1)
            turning = rng.random(f.n) < 0.4
            sup.phase[:] = rng.integers(0, 2, f.n)
            targets = np.where(rng.random(f.n)[:, None] < 0.5, f.goals, f.waiting)
            rep, clear = sup._pair_terms(est, known, turning, targets)
            rep0, clear0 = sup._pair_terms_numpy(est, known, turning, targets)
            assert np.array_equal(clear, clear0)
            if cfg.repulsion == "centroids":
                assert np.abs(rep - rep0).max() <= 1e-15 * max(np.abs(rep0).max(), 1e-300)
            else:
                assert np.array_equal(rep, rep0)
            repelled += int(rep.any(axis=2).sum())
    assert (repelled > 200) == (cfg.cr > 0)


def test_the_worst_overlap_over_a_run_is_the_worst_of_its_periods():
    """max_overlap_over_time (every period at once) equals the largest max_overlap period by
    period, on poses with overlapping, touching, far apart and lost triangles."""
    from acouman.experiments.summaries import max_overlap, max_overlap_over_time

    tri = Triangle()
    rng = np.random.default_rng(5)
    f = load_formation(FORMATIONS / "four-triangles.toml")
    poses = f.goals[None] + np.concatenate([rng.normal(0, 0.002, (60, f.n, 3)), rng.normal(0, 0.02, (60, f.n, 3))])
    poses[rng.random((120, f.n)) < 0.1] = np.nan
    per_period = [max_overlap(tri, p) for p in poses]
    assert max(per_period) > 1e-3  # some periods overlap by more than a millimetre
    assert max_overlap_over_time(tri, poses) == max(per_period)
    for k in (0, 7, 70):
        assert max_overlap_over_time(tri, poses[k:k + 1]) == per_period[k]
    assert max_overlap_over_time(tri, poses[:0]) == 0.0


def test_clearance_pairs_goal_keeps_the_clearance_between_docking_partners_only():
    """PlannerConfig(clearance_pairs="goal"): every period the controller's clearance applies
    between two objects heading for or at their goals and to no pair with a waiting object;
    "all" leaves it on every pair; anything else is refused."""
    from acouman.control.assembler import AssemblyController
    from acouman.control.planar import TriangleControllerConfig

    f = load_formation(FORMATIONS / "four-triangles.toml")
    cfg = TriangleControllerConfig(mpc_backend="numpy", particles=2, iterations=1)
    est = f.staging(0.02).copy()
    est[f.order[0]] = f.goals[f.order[0]]
    for mode in ("goal", "all"):
        ctrl = AssemblyController(f, cfg, PlannerConfig(clearance_pairs=mode), assign="file")
        ctrl.step(est, 0.0)
        pairs = ctrl.triangles.clearance_pairs
        if mode == "all":
            assert pairs is None
            continue
        heading = ctrl.supervisor.stage_of_objects() == ctrl.supervisor.GOAL
        assert heading.sum() == 1 and np.array_equal(pairs, heading[:, None] & heading[None, :])
        ctrl.supervisor.phase[:] = ctrl.supervisor.GOAL  # all heading for their goals
        ctrl.step(est, 0.04)
        assert ctrl.triangles.clearance_pairs.all()
    with pytest.raises(ConfigError, match="clearance_pairs"):
        PlannerConfig(clearance_pairs="none")


def test_wait_for_first_docks_a_ring_at_once():
    """wait_for="first": in the hexagon (a ring, each object touching the one before it) every
    object waits for the first only, so all five switch to their goals once it is placed; with
    "neighbours" only the second does."""
    f = load_formation(FORMATIONS / "hexagon.toml")
    first = f.order[0]
    for wait_for, switched in (("first", 6), ("neighbours", 2)):
        sup = AssemblySupervisor(f, PlannerConfig(wait_for=wait_for), assign="file")
        assert all(sup.predecessors(i) == [first] for i in f.order[1:]) == (wait_for == "first")
        est = f.waiting.copy()
        est[first] = f.goals[first]
        for k in range(5):
            sup.plan(0.04 * k, est)
        assert sup.phase.sum() == switched


def test_turn_priority_breaks_the_deadlock_of_two_turning_objects():
    """turn_priority: the object heading for its goal turns although a waiting one lies
    inside the disc it sweeps; the waiting one keeps holding its orientation. Without it both
    hold theirs. A placed group turned as one body turns back only with it."""
    f = load_formation(FORMATIONS / "hexagon.toml")
    first, second = f.order[0], f.order[1]
    est = f.waiting.copy()
    est[:, :2] *= 2.5  # the others well away
    est[first] = f.goals[first] + [0.004, 0.0, math.radians(100.0)]
    est[second] = est[first] + [0.0, 0.016, 0.0]  # 16 mm apart: each inside the other's disc
    est[second, 2] = f.goals[second, 2] + math.radians(100.0)
    for priority in (False, True):
        sup = AssemblySupervisor(f, PlannerConfig(turn_priority=priority, staging_distance=0.0,
                                                  rotational_symmetry=False), assign="file")  # the full turn
        ref = sup.plan(0.0, est)
        assert np.isclose(ref[first, 2], f.goals[first, 2]) == priority  # turns towards its goal
        assert np.isclose(ref[first, 2], est[first, 2]) != priority  # or holds
        assert np.isclose(ref[second, 2], est[second, 2])  # the waiting one gives way either way
    # the closed hexagon turned 30 degrees as one body about its centre: the pieces are in
    # place relative to one another, so with turn_priority each turns back; without, each holds
    a = math.radians(30.0)
    body = f.goals.copy()
    body[:, 0] = math.cos(a) * f.goals[:, 0] - math.sin(a) * f.goals[:, 1]
    body[:, 1] = math.sin(a) * f.goals[:, 0] + math.cos(a) * f.goals[:, 1]
    body[:, 2] += a
    for priority in (False, True):
        sup = AssemblySupervisor(f, PlannerConfig(turn_priority=priority, wait_for="first",
                                                  rotational_symmetry=False), assign="file")
        sup.phase[:] = sup.GOAL
        ref = sup.plan(0.0, body)
        assert np.allclose(ref[:, 2], f.goals[:, 2] if priority else body[:, 2])
    with pytest.raises(ConfigError, match="turn_priority"):
        PlannerConfig(turn_priority="yes")


def test_rotational_symmetry_turns_an_equilateral_triangle_at_most_60_degrees():
    """rotational_symmetry: an equilateral triangle's goal orientation repeats every 120
    degrees, so the target is the equivalent nearest the estimate; at 125 degrees from its
    goal an object counts as 5 degrees off, reaches it and turns back 5 degrees. Off: it turns
    the 125 degrees. Triangles without the symmetry keep the full turn, and the run's summary
    takes the orientation error modulo the same period (turn_when_clear off: the neighbours
    at their goals lie inside every disc)."""
    from acouman.control.assembly import symmetry_period
    from acouman.experiments.summaries import at_goals

    f = load_formation(FORMATIONS / "hexagon.toml")
    assert math.isclose(symmetry_period(f.triangle), 2 * math.pi / 3)
    assert symmetry_period(load_formation(FORMATIONS / "square.toml").triangle) == 2 * math.pi
    est = f.goals.copy()
    est[:, 2] += math.radians(125.0)
    for on in (True, False):
        sup = AssemblySupervisor(f, PlannerConfig(rotational_symmetry=on, turn_when_clear=False), assign="file")
        for k in range(4):
            ref = sup.plan(0.04 * k, est)
        turn = np.degrees(ref[:, 2] - est[:, 2])
        assert np.allclose(turn, -5.0 if on else -125.0)
        assert sup.closed() == on
    period = symmetry_period(f.triangle)
    assert at_goals(f.goals, est, 0.0015, math.radians(6.0), period).all()
    assert not at_goals(f.goals, est, 0.0015, math.radians(6.0)).any()
    sq = load_formation(FORMATIONS / "square.toml")
    sup = AssemblySupervisor(sq, PlannerConfig(rotational_symmetry=True, turn_when_clear=False), assign="file")
    e = sq.goals.copy()
    e[:, 2] += math.radians(125.0)
    assert np.allclose(np.degrees(sup.plan(0.0, e)[:, 2] - e[:, 2]), -125.0)
    with pytest.raises(ConfigError, match="rotational_symmetry"):
        PlannerConfig(rotational_symmetry=1)


def test_bottleneck_assignment_keeps_the_largest_turn_small():
    """assignment="bottleneck": the goals go by the assignment whose largest cost is least
    (of least sum among those); "sum" may leave one object a far larger cost. On square
    start poses (every goal with its own orientation) its largest cost is never above the
    sum's, and below it in some."""
    assert np.array_equal(AssemblySupervisor._bottleneck(np.array([[0.0, 3.0], [3.0, 5.0]])) < 1e5,
                          [[True, True], [True, False]])  # 5 goes, so the 0 + 5 pair cannot be chosen
    f = load_formation(FORMATIONS / "square.toml")
    rng = np.random.default_rng(5)
    lower = 0
    for _ in range(30):
        est = np.column_stack([rng.uniform(-0.04, 0.04, (f.n, 2)), rng.uniform(-np.pi, np.pi, f.n)])
        worst = {}
        for how in ("sum", "bottleneck"):
            sup = AssemblySupervisor(f, PlannerConfig(assignment=how))
            sup.plan(0.0, est)
            g = sup.staging.copy()
            g[f.order[0]] = f.goals[f.order[0]]
            e = est[sup.obj]
            cost = np.linalg.norm(e[:, :2] - g[:, :2], axis=1) + sup.rotation_cost * np.abs(
                (e[:, 2] - g[:, 2] + np.pi) % (2 * np.pi) - np.pi)
            worst[how] = cost.max()
        assert worst["bottleneck"] <= worst["sum"] + 1e-12
        lower += worst["bottleneck"] < worst["sum"] - 1e-9
    assert lower >= 3
    with pytest.raises(ConfigError, match="assignment"):
        PlannerConfig(assignment="max")


def test_release_leaves_a_closed_formation_alone_until_it_is_off():
    """release_position: with every estimate within 1 mm and 3 degrees of its goal the
    references are NaN (no focus); they come back once one is 1.5 times as far off, and stay
    while it lies between the two. Off (0): always references."""
    f = load_formation(FORMATIONS / "hexagon.toml")
    sup = AssemblySupervisor(f, PlannerConfig(release_position=0.001), assign="file")
    est = f.goals.copy()
    est[:, 0] += 0.0008
    assert np.isnan(sup.plan(0.0, est)).all() and sup.let_go
    est[2, 1] += 0.0008  # 1.13 mm off: still left alone (below 1.5 mm)
    assert np.isnan(sup.plan(0.04, est)).all()
    est[2, 2] += math.radians(5.0)  # 5 degrees, 1.67 times 3: control resumes
    assert np.isfinite(sup.plan(0.08, est)).all() and not sup.let_go
    est[2, 2] -= math.radians(5.0)  # back to 1.13 mm: above 1 mm, so control stays on
    assert np.isfinite(sup.plan(0.12, est)).all()
    off = AssemblySupervisor(f, PlannerConfig(), assign="file")
    assert np.isfinite(off.plan(0.0, f.goals)).all()
    # release_by="mean": one object 2.5 mm off among five at their goals is 0.42 mm on average
    est = f.goals.copy()
    est[0, 0] += 0.0025
    for how, alone in (("each", False), ("mean", True)):
        sup = AssemblySupervisor(f, PlannerConfig(release_position=0.001, release_by=how), assign="file")
        assert np.isnan(sup.plan(0.0, est)).all() == alone
    with pytest.raises(ConfigError, match="release_by"):
        PlannerConfig(release_by="max")
    for bad in ({"release_position": -0.001}, {"release_position": 0.002}, {"release_orientation": 0.0}):
        with pytest.raises(ConfigError, match="release_"):
            PlannerConfig(**bad)


def test_a_released_formation_gets_every_output_off():
    """The assembly controller leaves a released formation alone with every output off (duty
    0), not with the last field still on; control, points and outputs come back once an
    estimate has left the band. The shaper refuses targets that ask for both."""
    from acouman.array import TransducerArray
    from acouman.control.assembler import AssemblyController
    from acouman.control.planar import TriangleControllerConfig
    from acouman.shaping import FieldShaper, FieldTargets

    f = load_formation(FORMATIONS / "four-triangles.toml")
    cfg = TriangleControllerConfig(qr_scale=33.0, mpc_backend="numpy", particles=2, iterations=1, shaping="lm")
    ctrl = AssemblyController(f, cfg, PlannerConfig(release_position=0.001), assign="file")
    shaper = FieldShaper(TransducerArray.acouman16(), {"amplitude": "local_max"}, backend="numpy", start="detune")
    far = f.goals.copy()
    far[:, 0] += 0.003  # 3 mm off: controlled
    targets = ctrl.step(far, 0.0)
    assert not targets.off and len(targets.points) > 0
    res = shaper.shape(targets)
    assert res.ok and (res.duties > 0).all()
    for k in range(1, 4):
        targets = ctrl.step(f.goals.copy(), 0.04 * k)
    assert ctrl.supervisor.let_go and targets.off and len(targets.points) == 0
    assert np.array_equal(ctrl.triangles._last_u, np.zeros((f.n, 3)))  # the estimators: no input acts
    res = shaper.shape(targets)
    assert res.strategy == "off" and res.ok and (res.duties == 0).all()
    for k in range(4, 40):  # the estimates follow the camera out of the band
        targets = ctrl.step(far, 0.04 * k)
        if not targets.off:
            break
    assert not ctrl.supervisor.let_go and not targets.off and len(targets.points) > 0
    assert (shaper.shape(targets).duties > 0).all()
    with pytest.raises(ConfigError, match="output off"):
        FieldTargets("amplitude", np.zeros(1, int), np.zeros((1, 3)), np.ones(1), None, np.zeros((1, 3)), off=True)


def test_reassign_takes_a_formation_turned_by_its_symmetry_as_closed():
    """reassign: the closed hexagon turned 60 degrees as one body lies on its goals again,
    each piece on its neighbour's; with reassign the goals go anew and it counts as closed,
    without it every piece is sent back 11.5 mm. Not while some object still waits."""
    f = load_formation(FORMATIONS / "hexagon.toml")
    a = math.radians(60.0)
    body = f.goals.copy()
    body[:, 0] = math.cos(a) * f.goals[:, 0] - math.sin(a) * f.goals[:, 1]
    body[:, 1] = math.sin(a) * f.goals[:, 0] + math.cos(a) * f.goals[:, 1]
    body[:, 2] += a
    for on in (False, True):
        sup = AssemblySupervisor(f, PlannerConfig(reassign=on, turn_when_clear=False), assign="file")
        sup.plan(0.0, f.goals)  # assigned object i to goal i
        sup.phase[:] = sup.GOAL
        for k in range(1, 5):
            ref = sup.plan(0.04 * k, body)
        assert sup.closed() == on and (sup.reassigned == 1) == on
        step = np.linalg.norm(ref[:, :2] - body[:, :2], axis=1)
        assert (step < 1e-3).all() if on else (step > 1e-3).all()
        assert (sup.slot != np.arange(f.n)).all() == on  # every piece on another's goal
    sup = AssemblySupervisor(f, PlannerConfig(reassign=True), assign="file")
    sup.plan(0.0, f.waiting)
    sup.plan(0.04, body)  # the others still wait: no new assignment
    assert sup.reassigned == 0
    with pytest.raises(ConfigError, match="reassign"):
        PlannerConfig(reassign=1)



def test_a_placed_triangle_gets_its_second_focus_at_a_smaller_turn():
    """AssemblyController with second_focus_placed: a triangle heading for its goal and within
    3 mm of it has the placed threshold, the others the controller's second_focus; a placed
    triangle 12 degrees off gets its second point (beyond 8, below 20 degrees), a waiting one
    as far off does not."""
    from acouman.control.assembler import AssemblyController
    from acouman.control.planar import TriangleControllerConfig

    f = load_formation(FORMATIONS / "four-triangles.toml")
    cfg = TriangleControllerConfig(qr_scale=33.0, mpc_backend="numpy", particles=2, iterations=1,
                                   second_focus=math.radians(20.0))
    centre = f.order[0]
    measured = f.goals.copy()
    measured[centre, 2] += math.radians(12.0)
    for i in f.order[1:]:
        measured[i] = f.staging(0.020)[i]
        measured[i, 2] += math.radians(12.0)
    for placed, want in ((math.radians(8.0), True), (None, False)):
        ctrl = AssemblyController(f, cfg, PlannerConfig(), assign="file", second_focus_placed=placed)
        for k in range(6):
            targets = ctrl.step(measured, 0.04 * k)
        thr = ctrl.triangles.second_thresholds
        if placed is None:
            assert thr is None
        else:
            assert thr[centre] == placed and np.allclose(np.delete(thr, centre), math.radians(20.0))
        second = np.isfinite(ctrl.record()["second_point"][:, 0])
        assert second[centre] == want and not np.delete(second, centre).any()
        assert (np.count_nonzero(targets.objects == centre) == 2) == want
    with pytest.raises(ConfigError, match="second_focus_placed"):
        AssemblyController(f, cfg, PlannerConfig(), second_focus_placed=-0.1)


def test_rigid_groups_give_the_estimators_of_a_placed_group_one_bodys_inputs():
    """AssemblyController with rigid_groups: the triangles heading for their goals and near
    them, connected through the formation's contacts, form one group; one off its goal (or
    turned beyond 10 degrees) is alone; the estimators get group_inputs of the controller's
    inputs, and without the option the controller's own."""
    from acouman.control.assembler import AssemblyController
    from acouman.control.planar import TriangleControllerConfig, group_inputs

    f = load_formation(FORMATIONS / "four-triangles.toml")
    cfg = TriangleControllerConfig(qr_scale=33.0, mpc_backend="numpy", particles=2, iterations=1)
    ctrl = AssemblyController(f, cfg, PlannerConfig(wait_for="first"), assign="file", rigid_groups=True)
    rng = np.random.default_rng(3)
    measured = f.goals + rng.normal(0.0, [0.0003, 0.0003, 0.005], f.goals.shape)
    for k in range(12):
        targets = ctrl.step(measured, 0.04 * k)
    tri = ctrl.triangles
    assert np.array_equal(tri.input_groups, np.zeros(f.n, int))
    pushed = tri._last_u
    want = group_inputs(targets.u, tri.estimate[:, :2], tri.input_groups, cfg.translation.g, cfg.rotation.g,
                        tri._gyration2)
    assert np.allclose(pushed, want) and not np.allclose(pushed, targets.u)
    est = tri.estimate.copy()
    outer = f.order[1]
    est[outer, 0] += 0.005
    groups = ctrl.groups(est)
    assert groups[outer] == -1 and (np.delete(groups, outer) == 0).all()
    est = tri.estimate.copy()
    est[f.order[0], 2] += math.radians(15.0)  # the centre turned: the outer ones touch only it
    assert (ctrl.groups(est) == -1).all()
    plain = AssemblyController(f, cfg, PlannerConfig(wait_for="first"), assign="file")
    for k in range(12):
        targets = plain.step(measured, 0.04 * k)
    assert plain.triangles.input_groups is None and np.array_equal(plain.triangles._last_u, targets.u)
    with pytest.raises(ConfigError, match="group_radius"):
        AssemblyController(f, cfg, PlannerConfig(), group_radius=0.0)
    from acouman.experiments.tasks import AssemblyRunConfig

    with pytest.raises(ConfigError, match="rigid_groups"):
        AssemblyRunConfig(rigid_groups=1)


def _turned(goals: np.ndarray, angle: float) -> np.ndarray:
    """The goal poses turned by ``angle`` about their centroids' mean, as one body."""
    c = goals[:, :2].mean(axis=0)
    out = goals.copy()
    d = goals[:, :2] - c
    out[:, 0] = c[0] + math.cos(angle) * d[:, 0] - math.sin(angle) * d[:, 1]
    out[:, 1] = c[1] + math.sin(angle) * d[:, 0] + math.cos(angle) * d[:, 1]
    out[:, 2] += angle
    return out


def test_turn_veto_withdraws_the_foci_that_turn_a_closed_formation_further():
    """turn_veto: with the whole hexagon one rigid group turned 3 degrees, the foci whose
    field (the array's single focus on the bonded pieces) turns it the same way are withdrawn,
    those turning it back are kept; within the threshold nothing is; the hook takes the
    withdrawn objects' points away and zeroes their inputs; a bad value is refused."""
    from acouman.control.assembler import AssemblyController
    from acouman.control.planar import TriangleControllerConfig

    from acouman.array import TransducerArray
    from acouman.simrig.plants import formation_turns

    f = load_formation(FORMATIONS / "hexagon.toml")
    cfg = TriangleControllerConfig(qr_scale=33.0, mpc_backend="numpy", particles=2, iterations=1, shaping="lm")
    asked = []

    def model():
        asked.append(1)
        return formation_turns(TransducerArray.acouman16(), f, ctrl.triangles.table, cfg.z)

    ctrl = AssemblyController(f, cfg, PlannerConfig(), assign="file", rigid_groups=True,
                              turn_veto=math.radians(1.0), turn_model=model)
    turns = ctrl.field_turns()
    assert turns.shape == (f.n, ctrl.triangles.table.m) and np.isfinite(turns).all()
    assert (turns > 0).any() and (turns < 0).any()
    est = _turned(f.goals, math.radians(3.0))
    ctrl.supervisor.plan(0.0, est)  # assigns goal i to triangle i
    assert ctrl.formation_turn(est) == pytest.approx(math.radians(3.0), rel=1e-9)
    ahead = np.argmax(turns, axis=1)  # per goal, the table point that turns the formation most the same way
    back = np.argmin(turns, axis=1)
    for pick, withdrawn in ((ahead, True), (back, False)):
        assert (ctrl._turn_drop(np.arange(f.n), pick, est) == withdrawn).all()
    small = _turned(f.goals, math.radians(0.5))
    assert not ctrl._turn_drop(np.arange(f.n), ahead, small).any()
    # through the controller's period: the whole formation in one group, turned 3 degrees
    ctrl.supervisor.phase[:] = ctrl.supervisor.GOAL
    checked = 0
    for k in range(30):
        before = ctrl.vetoed
        targets = ctrl.step(est, 0.04 * k)
        if ctrl.vetoed > before:  # this period withdrew some: no point and no input for them
            dropped = np.setdiff1d(np.arange(f.n), targets.objects)
            assert len(dropped) == ctrl.vetoed - before
            assert np.array_equal(targets.u[dropped], np.zeros((len(dropped), 3)))
            checked += 1
    assert (ctrl.triangles.input_groups == 0).all()
    assert checked > 0 and len(asked) == 1  # the model is asked once
    with pytest.raises(ConfigError, match="turn_model"):
        AssemblyController(f, cfg, PlannerConfig(), rigid_groups=True, turn_veto=0.02)
    with pytest.raises(ConfigError, match="rigid_groups"):
        AssemblyController(f, cfg, PlannerConfig(), turn_veto=0.02, turn_model=model)
    with pytest.raises(ConfigError, match="turn_veto"):
        AssemblyController(f, cfg, PlannerConfig(), rigid_groups=True, turn_veto=-0.1, turn_model=model)
    from acouman.experiments.tasks import AssemblyRunConfig

    with pytest.raises(ConfigError, match="turn_veto"):
        AssemblyRunConfig(turn_veto=float("nan"))
    with pytest.raises(ConfigError, match="rigid_groups"):
        AssemblyRunConfig(turn_veto=0.02, rigid_groups=False)


def test_convex_hull_and_many_separations_match_the_pairwise_test():
    """convex_hull keeps the extreme points counter-clockwise; separations of one polygon from
    many triangles at once equal separation pair by pair, apart and overlapping."""
    from acouman.geometry import convex_hull, separations

    def chain(P):  # Andrew's monotone chain, the reference
        P = P[np.lexsort((P[:, 1], P[:, 0]))]

        def half(pts):
            out = []
            for p in pts:
                while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                         - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                    out.pop()
                out.append(p)
            return out

        return np.array(half(P)[:-1] + half(P[::-1])[:-1])

    square = convex_hull(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.5, 0.0]]))
    assert len(square) == 4 and {tuple(p) for p in square} == {(0, 0), (1, 0), (1, 1), (0, 1)}
    x, y = square[:, 0], square[:, 1]
    assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0  # counter-clockwise
    rng = np.random.default_rng(5)
    tri = Triangle()
    signs = set()
    for _ in range(50):
        pts = rng.normal(0, 0.02, (9, 2))
        P = convex_hull(pts)
        assert np.array_equal(P, chain(pts))
        poses = np.column_stack([rng.normal(0, 0.04, (6, 2)), rng.uniform(-np.pi, np.pi, 6)])
        V, N = tri.outlines_many(poses)
        many = separations(P, V, N)
        one = np.array([separation(P, v) for v in V])
        assert np.allclose(many, one, atol=1e-15)
        signs |= set(np.sign(one))
    assert signs == {-1.0, 1.0}  # both sides tested


def _centre_through_a_waiting_piece(cfg, periods=150):
    """Planner-only kinematics: the centre starts 50 mm from its goal with the apex piece, on
    its way to staging, lying across the centre's way; each pose moves halfway to its
    reference every period. The closest the two outlines come and the supervisor."""
    f = load_formation(FORMATIONS / "four-triangles.toml")
    sup = AssemblySupervisor(f, cfg, assign="file")
    est = f.staging(cfg.staging_distance).copy()
    est[0] = [0.040, 0.030, math.pi]
    est[1] = [0.010, 0.012, 0.0]
    closest = math.inf
    for k in range(periods):
        ref = sup.plan(0.04 * k, est)
        closest = min(closest, separation(f.triangle.world_vertices(*est[0]), f.triangle.world_vertices(*est[1])))
        est = est + 0.5 * (np.where(np.isfinite(ref), ref, est) - est)
    return closest, sup, est, f


def test_a_waiting_piece_gets_out_of_the_way_of_the_travelling_centre():
    """yield_margin with yield_slow: the piece lying across the centre's way is sent off the
    way and the centre slows while it is in it, so that the two never touch (without them the
    outlines run into each other); the centre still reaches its goal."""
    closest, sup, est, f = _centre_through_a_waiting_piece(PlannerConfig(yield_margin=0.0))
    assert closest < 0 and sup.yields == 0 and sup.slowed == 0
    closest, sup, est, f = _centre_through_a_waiting_piece(PlannerConfig(yield_margin=0.005, yield_slow=True))
    assert closest > 0.0005
    assert sup.yields >= 10 and sup.slowed >= 10
    assert np.linalg.norm(est[0, :2] - f.goals[0, :2]) < 0.001
    # a piece off the way keeps its own target, and nothing yields to an object near its goal
    sup = AssemblySupervisor(f, PlannerConfig(yield_margin=0.005, yield_slow=True), assign="file")
    e = f.staging(0.02).copy()
    e[0] = [0.040, 0.030, math.pi]
    e[1] = [0.010, -0.040, 0.0]
    sup.plan(0.0, e)
    assert not sup.yielding.any() and sup.yields == 0
    e[0] = f.goals[0] + [0.003, 0.0, 0.0]  # within waiting_distance + reach_waiting of its goal
    e[1] = f.goals[1] + [0.006, 0.0, 0.0]  # close to the centre, but not in a long way's path
    sup.plan(0.04, e)
    assert not sup.yielding.any()
    for bad in (-0.001, 0.03, float("nan")):
        with pytest.raises(ConfigError, match="yield_margin"):
            PlannerConfig(yield_margin=bad)
    with pytest.raises(ConfigError, match="yield_slow"):
        PlannerConfig(yield_slow="yes")


def test_window_fit_is_the_least_squares_line_through_each_objects_poses():
    """window_fit: per object and coordinate, the value at the last row and the slope of the
    least-squares line (np.polyfit), skipping missed rows; NaN with fewer than two rows seen."""
    from acouman.control.assembler import window_fit

    rng = np.random.default_rng(3)
    w = rng.normal(size=(12, 3, 3)) + np.arange(12)[:, None, None] * np.array([0.5, -0.2, 0.1])
    w[[2, 7], 1, :] = np.nan  # object 1 missed twice
    w[:-1, 2, :] = np.nan  # object 2 seen once
    pose, vel = window_fit(w, 0.04)
    t = (np.arange(12) - 11) * 0.04
    for i in range(2):
        for c in range(3):
            ok = np.isfinite(w[:, i, c])
            slope, value = np.polyfit(t[ok], w[ok, i, c], 1)
            assert pose[i, c] == pytest.approx(value, abs=1e-10)
            assert vel[i, c] == pytest.approx(slope, abs=1e-8)
    assert np.isnan(pose[2]).all() and np.isnan(vel[2]).all()


def test_rigid_correction_sends_a_closed_formation_along_one_rigid_motion():
    """rigid_targets: poses that are the goals moved as one body get their goals back; with
    one piece off its place, the others' targets stay a rigid image of their poses (blend 0)
    and blend 1 gives the goals. Through the controller's period, a formation in one rigid
    group gets those targets from the fitted poses once half the window is in, the
    supervisor sends its objects there, and a group that breaks drops them."""
    from acouman.control.assembler import AssemblyController
    from acouman.control.planar import TriangleControllerConfig
    from acouman.experiments.tasks import AssemblyRunConfig

    f = load_formation(FORMATIONS / "four-triangles.toml")
    cfg = TriangleControllerConfig(qr_scale=33.0, mpc_backend="numpy", particles=2, iterations=1, shaping="lm")
    goals = np.asarray(f.goals, float)

    def build(**kw):
        c = AssemblyController(f, cfg, PlannerConfig(), assign="file", rigid_groups=True, rigid_correction=True, **kw)
        c.supervisor.plan(0.0, goals)  # goal i to triangle i
        return c

    moved = _turned(goals, math.radians(2.0))
    moved[:, :2] += [0.0008, -0.0005]
    np.testing.assert_allclose(build(rigid_blend=0.0).rigid_targets(moved), goals, atol=1e-12)
    off = moved.copy()
    off[1, :2] += [0.0, 0.0009]  # the apex slid 0.9 mm along its edge
    tg = build(rigid_blend=0.0).rigid_targets(off)
    assert np.abs(tg - goals).max() > 1e-4
    dist = lambda P: np.hypot(*(P[:, None, :2] - P[None, :, :2]).transpose(2, 0, 1))
    np.testing.assert_allclose(dist(tg), dist(off), atol=1e-12)  # one rigid motion for all
    np.testing.assert_allclose(np.diff(tg[:, 2] - off[:, 2]), 0.0, atol=1e-12)
    np.testing.assert_allclose(build(rigid_blend=1.0).rigid_targets(off), goals, atol=1e-12)
    # through the period: the closed formation, seen still, 2 degrees and 1 mm off
    ctrl = build()
    sup = ctrl.supervisor
    sup.phase[:] = sup.GOAL
    for k in range(11):
        ctrl.step(off, 0.04 * k)
        assert sup.goal_override is None  # fewer than half of the 25 periods in
    ctrl.step(off, 0.44)
    assert (ctrl.triangles.input_groups == 0).all() and ctrl.corrected == 1
    expect = ctrl.rigid_targets(off)  # a still formation: the fitted line is the pose
    np.testing.assert_allclose(sup.goal_override, expect, atol=1e-9)
    ref = sup.plan(0.52, off)
    way = ref[:, :2] - off[:, :2]  # the references head for the corrected targets, not the goals
    to_target = expect[:, :2] - off[:, :2]
    assert ((way * to_target).sum(axis=1) > 0).all()
    blind = build()  # in one group, but a piece the camera saw in one period only: back to its goal
    blind.triangles.input_groups = np.zeros(f.n, int)
    blind.supervisor.goal_override = expect.copy()  # last period's
    missed = off.copy()
    missed[2] = np.nan
    blind._window.extend([off] + [missed] * 23)
    blind._correct(off, missed)
    assert blind.supervisor.goal_override is None and blind.corrected == 0
    far = off.copy()
    far[3, :2] += 0.01  # a piece 10 mm away: no longer one group
    ctrl.step(far, 0.56)
    assert sup.goal_override is None
    with pytest.raises(ConfigError, match="rigid_groups"):
        AssemblyController(f, cfg, PlannerConfig(), rigid_correction=True)
    assert AssemblyRunConfig().rigid_correction is True  # on by default, where there are rigid groups
    assert AssemblyRunConfig(rigid_groups=False).rigid_correction is False
    for bad in ({"rigid_blend": 1.5}, {"rigid_window": 2}, {"rigid_correction": "yes"},
                {"rigid_correction": True, "rigid_groups": False}):
        with pytest.raises(ConfigError, match="rigid"):
            AssemblyRunConfig(**bad)


def test_rigid_residuals_take_out_the_formations_least_squares_motion():
    """rigid_residuals, every frame at once, against least_squares_turn frame by frame: zero
    for a formation moved as one body, and for one piece slid along its edge the distances
    that the rigid motion fitted to the others leaves."""
    from acouman.control.assembler import least_squares_turn, rigid_residuals

    f = load_formation(FORMATIONS / "four-triangles.toml")
    G = np.asarray(f.goals, float)
    rng = np.random.default_rng(5)
    frames = G[None] + np.concatenate([rng.normal(scale=0.001, size=(7, 4, 2)), rng.normal(scale=0.03, size=(7, 4, 1))],
                                      axis=2)
    R = rigid_residuals(frames, G)
    for k in range(7):
        phi, a, cb = least_squares_turn(frames[k], G)
        c, s = math.cos(phi), math.sin(phi)
        img = np.stack([cb[0] + c * a[:, 0] - s * a[:, 1], cb[1] + s * a[:, 0] + c * a[:, 1]], axis=1)
        np.testing.assert_allclose(R[k], np.hypot(*(img - G[:, :2]).T), atol=1e-15)
    moved = _turned(G, math.radians(4.0))
    moved[:, :2] += [0.002, -0.001]
    np.testing.assert_allclose(rigid_residuals(moved, G), 0.0, atol=1e-15)
    slid = G.copy()
    slid[1, 1] += 0.001  # the apex 1 mm along its edge
    r = rigid_residuals(slid, G)
    assert 0.2e-3 < r[1] < 1e-3 and r.argmax() == 1  # the turn fitted to all takes up part of it


def _offsets_log(path, slide: float, close_at: int) -> None:
    """A log of four triangles that come onto their goals at period ``close_at``, the apex
    slid ``slide`` m along its edge from then on."""
    from acouman.runtime.log import RunLog

    f = load_formation(FORMATIONS / "four-triangles.toml")
    G = np.asarray(f.goals, float)
    tri = {"base": f.triangle.base, "height": f.triangle.height}
    log = RunLog(path, {"goals": G}, {"task": "assembly", "formation": {"name": f.name, "triangle": tri}})
    for k in range(100):
        q = G.copy()
        if k < close_at:
            q[:, 0] += 0.02  # 20 mm away
        else:
            q[1, 1] += slide
        log.record(t=k * 0.04, true=q, slot=np.arange(4))
    log.flush(complete=True)


def test_the_assembly_offsets_figure_follows_each_closed_formation(tmp_path):
    """plot_assembly_offsets: one line per closed run from its closing, the medians 2 s after
    closing and at the end per outcome, runs never closed or without a log left out; the
    command refuses results with no log of a closed formation, in one line."""
    from acouman.control.assembler import rigid_residuals
    from acouman.figures.runs import formation_offsets, plot_assembly_offsets

    f = load_formation(FORMATIONS / "four-triangles.toml")
    G = np.asarray(f.goals, float)
    _offsets_log(tmp_path / "a.npz", 0.0003, 5)
    _offsets_log(tmp_path / "b.npz", 0.002, 10)
    _offsets_log(tmp_path / "c.npz", 0.0, 100)  # never closes
    o = formation_offsets(tmp_path / "b.npz")
    assert o["t"][0] == 0.0 and len(o["t"]) == 90
    slid = G.copy()
    slid[1, 1] += 0.002
    np.testing.assert_allclose(o["offset"], rigid_residuals(slid, G).max())
    assert formation_offsets(tmp_path / "c.npz") is None
    res = {"benchmark": "assembly", "settings": {"formation": "four-triangles.toml"},
           "runs": [{"seed": 1, "success": True, "log": str(tmp_path / "a.npz")},
                    {"seed": 2, "success": False, "log": str(tmp_path / "b.npz")},
                    {"seed": 3, "success": False, "log": str(tmp_path / "c.npz")},
                    {"seed": 4, "success": False, "log": str(tmp_path / "gone.npz")}]}
    out = tmp_path / "offsets.png"
    s = plot_assembly_offsets([res], out)["four-triangles, seeds 1-4"]
    assert out.stat().st_size > 10_000 and s["runs"] == 2
    assert s["succeeded"]["n"] == 1 and s["failed"]["n"] == 1
    a = G.copy()
    a[1, 1] += 0.0003
    assert s["succeeded"]["end_mm"] == pytest.approx(rigid_residuals(a, G).max() * 1e3)
    assert s["failed"]["after_mm"] == pytest.approx(rigid_residuals(slid, G).max() * 1e3)
    never = tmp_path / "never.json"  # a log, of a formation that never closed
    never.write_text(json.dumps({**res, "runs": res["runs"][2:]}))
    r = _cli("figure", "assembly-offsets", str(never), "--out", str(tmp_path / "e.png"))
    assert r.returncode == 2 and "no run log of a closed formation" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    gone = tmp_path / "gone.json"  # no log at all: the file is named
    gone.write_text(json.dumps({**res, "runs": res["runs"][3:]}))
    r = _cli("figure", "assembly-offsets", str(gone), "--out", str(tmp_path / "g.png"))
    assert r.returncode == 2 and "gone.json: none of its run logs exists" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    full = tmp_path / "full.json"
    full.write_text(json.dumps(res))
    r = _cli("figure", "assembly-offsets", str(full), "--out", str(tmp_path / "f.png"))
    assert r.returncode == 0 and "succeeded 1" in r.stdout and "failed 1" in r.stdout
