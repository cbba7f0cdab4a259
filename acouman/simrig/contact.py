"""Contact and adhesion between floating triangles in the simulated rig.

Each triangle's edges carry ``samples`` points. For every pair of triangles close enough to
touch, and both ways round, each sample point of one is tested against the other:

* inside the other (penetration ``p`` along the nearest edge's normal ``n``): a spring-damper
  pushes them apart, ``k p - c v_n`` per sample, never pulling;
* outside, within ``adhesion_range`` of an edge of the other that faces its own edge
  and beside it: capillary attraction along ``-n``,
  falling linearly from its full value at contact to zero at the range. Its strength is
  ``adhesion`` m/s^2 per metre of facing edge, so two flush edges pull with
  ``adhesion x length``; the torque of the samples pulls facing edges flush (edges within
  ``facing_angle`` of anti-parallel count as facing);
* within contact (inside, or within half the range), viscous friction on the relative
  tangential velocity, ``friction`` 1/s per metre of edge;
* once two edges lie flush (within ``bond_gap`` and ``bond_angle``, sharing more than
  ``bond_length``), the surface tension holds them: a bond of two springs at the ends of the
  common segment (``bond_stiffness`` 1/s^2 each, ``bond_damping`` 1/s) holds the edges
  together and flush, while along the edge the meniscus only drags (``bond_shear_damping``
  1/s), so a controller can still slide a piece into place. It lets go only if the edges
  slide ``bond_slide`` apart or a spring's pull exceeds ``bond_strength`` (m/s^2; the default is 20 times what one focus
  gives). The bond replaces the pair's attraction. This is what keeps an assembled formation
  together against the foci that push its members.

Forces act at the sample points, so they turn the triangles as well as push them (the
rotational inertia is the uniform triangle's). A bond's force acts on both triangles at one
point, midway between its two anchors, so that bonds, like every other contact force here,
leave the pair's total angular momentum unchanged. A point more than ``max_penetration`` inside
after a step is moved out (half each) and the approach stopped; once per control period,
pairs whose outlines overlap by more than that (corner slivers no sample sees deep) are
moved apart along the separating axis, so overlaps stay near it. Accelerations are per unit mass, as the rest of
the plant's model. The integration step must resolve the contact stiffness: 2 ms with the
defaults (stiffness x step^2 stays far below the explicit limit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..geometry import gyration2, outward_normals

__all__ = ["ContactConfig", "TriangleContacts"]


def _push_apart(q: np.ndarray, v: np.ndarray, i: int, j: int, n: np.ndarray, depth: float) -> None:
    """Move triangles i and j (poses ``q``, velocities ``v``) apart by ``depth`` along the unit
    axis ``n`` (pointing from i to j), half each, and remove the approaching part of their
    relative velocity along it."""
    shift = 0.5 * depth * n
    q[i, :2] -= shift
    q[j, :2] += shift
    vn = (v[j, :2] - v[i, :2]) @ n
    if vn < 0:
        v[i, :2] += 0.5 * vn * n
        v[j, :2] -= 0.5 * vn * n


@dataclass
class ContactConfig:
    """Contact and adhesion parameters (SI; accelerations per unit mass)."""

    stiffness: float = 1000.0  # 1/s^2 per sample and metre of penetration
    damping: float = 5.0  # 1/s per sample
    adhesion: float = 4.0  # m/s^2 per metre of facing edge
    adhesion_range: float = 0.001  # m
    friction: float = 1000.0  # 1/s per metre of edge
    samples: int = 5  # per edge, ends included
    step: float = 0.002  # s, the integration step while any pair is close
    bond_gap: float = 0.0002  # m
    bond_angle: float = 0.02  # rad
    bond_length: float = 0.003  # m
    bond_stiffness: float = 5000.0  # 1/s^2 per spring
    bond_damping: float = 20.0  # 1/s per spring
    bond_strength: float = 0.5  # m/s^2 per spring (0.1 mm of stretch)
    bond_shear_damping: float = 20.0  # 1/s per spring, along the edge
    bond_slide: float = 0.005  # m: slid this far, the edges part
    facing_angle: float = 0.436  # rad (25 degrees): edges this close to anti-parallel attract
    max_penetration: float = 0.0001  # m: deeper, the pair is moved apart

    def __post_init__(self) -> None:
        for k in ("stiffness", "damping", "adhesion", "friction"):
            if not getattr(self, k) >= 0:
                raise ConfigError(f"contact {k} must be non-negative")
        if not self.adhesion_range > 0 or not 0 < self.step <= 0.01:
            raise ConfigError("contact adhesion_range must be positive and step in (0, 10 ms]")
        if self.samples < 2:
            raise ConfigError("contact samples must be at least 2 per edge")


class TriangleContacts:
    """Contact accelerations for identical triangles with local vertices ``vertices`` (3, 2)."""

    def __init__(self, vertices: np.ndarray, config: ContactConfig | None = None) -> None:
        self.config = cfg = config or ContactConfig()
        V = np.asarray(vertices, float)
        self.V = V
        d = np.roll(V, -1, axis=0) - V
        L = np.linalg.norm(d, axis=1)
        self.N = outward_normals(V)  # local
        s = np.linspace(0.0, 1.0, cfg.samples)
        self.S = (V[:, None, :] + s[None, :, None] * d[:, None, :]).reshape(-1, 2)  # (3 m, 2)
        self.edge = np.repeat(np.arange(3), cfg.samples)
        self.w = np.repeat(L / cfg.samples, cfg.samples)  # edge length per sample
        self.radius = float(np.linalg.norm(V, axis=1).max())
        self.rho2 = gyration2(V)  # I / m of a uniform triangle about its centroid
        self.last_penetration = 0.0
        self._deep: list[tuple[int, int, float, np.ndarray]] = []
        #: (i, j) -> anchors in i's frame (2, 2) and in j's frame (2, 2)
        self.bonds: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.bond_normals: dict[tuple[int, int], np.ndarray] = {}  # i's edge normal towards j, i's frame
        self.broken = 0
        self._triu: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        # local samples, vertices, edge normals and each sample's own-edge normal, as columns
        L = np.vstack([self.S, V, self.N, self.N[self.edge]])  # (2 M + 6, 2)
        self._local_c = L[:, 0] + 1j * L[:, 1]
        self._bond_cache: tuple | None = None
        self._next = np.array([1, 2, 0]) + self.S.shape[0]  # columns of the vertices i + 1
        self._cols = np.arange(self.S.shape[0])[None, :]

    def update_bonds(self, q: np.ndarray) -> None:
        """Weld pairs whose edges have come flush (call once per control period)."""
        from ..geometry import touching_edges

        cfg = self.config
        if cfg.bond_stiffness <= 0:
            return
        V, _, _ = self.world(q)
        for i, j in self.pairs(q):
            if i > j or (i, j) in self.bonds:
                continue
            for ea, _, L in touching_edges(V[i], V[j], cfg.bond_gap, cfg.bond_angle):
                if L < cfg.bond_length:
                    continue
                a0, a1 = V[i][ea], V[i][(ea + 1) % 3]
                t = (a1 - a0) / np.linalg.norm(a1 - a0)
                b = [V[j][k] for k in range(3)]
                s = sorted(float((p - a0) @ t) for p in b if abs((p - a0) @ np.array([t[1], -t[0]])) < 2 * cfg.bond_gap)
                lo, hi = max(0.0, min(s) if s else 0.0), min(float(np.linalg.norm(a1 - a0)), max(s) if s else 0.0)
                if hi - lo < cfg.bond_length:
                    lo, hi = 0.5 * (lo + hi) - 0.5 * L, 0.5 * (lo + hi) + 0.5 * L
                W = np.array([a0 + lo * t, a0 + hi * t])  # ends of the common segment, world
                self.bonds[(int(i), int(j))] = (self._local(W, q[i]), self._local(W, q[j]))
                c, s_ = np.cos(q[i, 2]), np.sin(q[i, 2])
                self.bond_normals[(int(i), int(j))] = np.array([t[1], -t[0]]) @ np.array([[c, -s_], [s_, c]]) * (
                    1.0 if (np.array([t[1], -t[0]]) @ (q[j, :2] - q[i, :2])) > 0 else -1.0)
                break

    @staticmethod
    def _local(W: np.ndarray, pose: np.ndarray) -> np.ndarray:
        c, s = np.cos(pose[2]), np.sin(pose[2])
        R = np.array([[c, -s], [s, c]])
        return (W - pose[:2]) @ R

    def _bond_accelerations_reference(self, q: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:
        """The bonds' accelerations bond by bond (the reference of :meth:`_bond_accelerations`)."""
        cfg = self.config
        for (i, j), (ai, aj) in list(self.bonds.items()):
            ci, si = np.cos(q[i, 2]), np.sin(q[i, 2])
            cj, sj = np.cos(q[j, 2]), np.sin(q[j, 2])
            ri = ai @ np.array([[ci, si], [-si, ci]])
            rj = aj @ np.array([[cj, sj], [-sj, cj]])
            pi, pj = ri + q[i, :2], rj + q[j, :2]
            vi = v[i, :2] + v[i, 2] * np.column_stack([-ri[:, 1], ri[:, 0]])
            vj = v[j, :2] + v[j, 2] * np.column_stack([-rj[:, 1], rj[:, 0]])
            n = self.bond_normals[(i, j)] @ np.array([[ci, si], [-si, ci]])  # i's edge normal, world
            t = np.array([-n[1], n[0]])
            gap = (pj - pi) @ n  # (2,)
            slide = (pj - pi) @ t
            if np.abs(cfg.bond_stiffness * gap).max() > cfg.bond_strength or np.abs(slide).max() > cfg.bond_slide:
                del self.bonds[(i, j)]
                self.broken += 1
                continue
            dv = vj - vi
            # the meniscus holds the edges together and flush; along the edge it only drags
            F = ((cfg.bond_stiffness * gap + cfg.bond_damping * (dv @ n))[:, None] * n
                 + (cfg.bond_shear_damping * (dv @ t))[:, None] * t)  # on i and -F on j, both at m
            m = 0.5 * (pi + pj)  # (2, 2): midway between the anchors
            mi, mj = m - q[i, :2], m - q[j, :2]
            out[i, :2] += F.sum(0)
            out[j, :2] -= F.sum(0)
            out[i, 2] += float(np.sum(mi[:, 0] * F[:, 1] - mi[:, 1] * F[:, 0])) / self.rho2
            out[j, 2] -= float(np.sum(mj[:, 0] * F[:, 1] - mj[:, 1] * F[:, 0])) / self.rho2

    def project(self, q: np.ndarray, v: np.ndarray) -> None:
        """Move pairs that the last :meth:`accelerations` found overlapping by more than
        ``max_penetration`` apart (half each, along the contact normal) and stop their
        approach: the spring alone lets a fast corner in too deep."""
        lim = self.config.max_penetration
        for i, j, pen, n in self._deep:
            shift = 0.5 * (pen - lim) * n
            q[i, :2] += shift
            q[j, :2] -= shift
            vn = (v[i, :2] - v[j, :2]) @ n
            if vn < 0:
                v[i, :2] -= 0.5 * vn * n
                v[j, :2] += 0.5 * vn * n
        self._deep = []

    def separate(self, q: np.ndarray, v: np.ndarray) -> float:
        """Move any pair of triangles whose outlines overlap by more than ``max_penetration``
        apart along the separating axis (half each) and stop their approach; the worst
        overlap found (m). Catches corner slivers that no sample point sees deep.

        The separating-axis test of every close pair at once (as
        :func:`acouman.geometry.separation_axis`: each edge of either triangle, the first
        largest separation wins); the moves, rare, pair by pair in order."""
        worst = 0.0
        lim = self.config.max_penetration
        P = self.pairs(q)
        P = P[P[:, 0] < P[:, 1]]
        if len(P) == 0:
            return worst
        V, _, _ = self.world(q)
        A, B = V[P[:, 0]], V[P[:, 1]]  # (K, 3, 2)
        seps, axes = [], []
        for Pv, Qv, sign in ((A, B, 1.0), (B, A, -1.0)):
            d = np.roll(Pv, -1, axis=1) - Pv
            d /= np.sqrt((d * d).sum(axis=2))[..., None]
            x, y = Pv[..., 0], Pv[..., 1]
            ccw = (x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y).sum(axis=1) > 0
            n = np.stack([d[..., 1], -d[..., 0]], -1) * np.where(ccw, 1.0, -1.0)[:, None, None]  # (K, 3, 2)
            # min over Q's vertices of (Q - v) . n, for each edge (vertex v, normal n) of P
            s = np.einsum("kqj,kej->keq", Qv, n) - np.einsum("kej,kej->ke", Pv, n)[..., None]
            seps.append(s.min(axis=2))
            axes.append(sign * n)
        S = np.concatenate(seps, axis=1)  # (K, 6)
        N = np.concatenate(axes, axis=1)  # (K, 6, 2)
        best = np.argmax(S, axis=1)
        rows = np.arange(len(P))
        sep, axis = S[rows, best], N[rows, best]
        worst = max(worst, float((-sep).max()))
        for k in np.flatnonzero(-sep > lim):
            _push_apart(q, v, int(P[k, 0]), int(P[k, 1]), axis[k], -sep[k] - lim)
        return worst

    def separate_reference(self, q: np.ndarray, v: np.ndarray) -> float:
        """Move any pair of triangles whose outlines overlap by more than ``max_penetration``
        apart along the separating axis (half each) and stop their approach; the worst
        overlap found (m). :meth:`separate` pair by pair with :func:`acouman.geometry.separation_axis`
        (the tests' reference)."""
        from ..geometry import separation_axis

        worst = 0.0
        lim = self.config.max_penetration
        V, _, _ = self.world(q)
        for i, j in self.pairs(q):
            if i > j:
                continue
            s, n = separation_axis(V[i], V[j])
            worst = max(worst, -s)
            if -s > lim:
                _push_apart(q, v, i, j, n, -s - lim)
        return worst

    def world(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (n, 2, 2)
        V = np.einsum("nij,kj->nki", R, self.V) + q[:, None, :2]
        N = np.einsum("nij,kj->nki", R, self.N)
        S = np.einsum("nij,kj->nki", R, self.S) + q[:, None, :2]
        return V, N, S

    def pairs(self, q: np.ndarray) -> np.ndarray:
        """Ordered pairs (k, 2) of triangles close enough to touch: each close pair (i < j,
        in :func:`numpy.triu_indices` order) as (i, j), then all of them again as (j, i)."""
        n = q.shape[0]
        ij = self._triu.get(n)
        if ij is None:
            ij = self._triu[n] = np.triu_indices(n, 1)
        i, j = ij
        dx = q[i, 0] - q[j, 0]
        dy = q[i, 1] - q[j, 1]
        near = np.sqrt(dx * dx + dy * dy) < 2 * self.radius + self.config.adhesion_range
        i, j = i[near], j[near]
        out = np.empty((2 * i.shape[0], 2), dtype=int)
        k = i.shape[0]
        out[:k, 0], out[:k, 1], out[k:, 0], out[k:, 1] = i, j, j, i
        return out

    def pairs_reference(self, q: np.ndarray) -> np.ndarray:
        """:meth:`pairs` as first written (the tests' reference)."""
        n = q.shape[0]
        i, j = np.triu_indices(n, 1)
        near = np.linalg.norm(q[i, :2] - q[j, :2], axis=1) < 2 * self.radius + self.config.adhesion_range
        i, j = i[near], j[near]
        return np.column_stack([np.concatenate([i, j]), np.concatenate([j, i])]).astype(int)

    def _bond_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
        """The bonds as arrays: i, j (B,), anchors in i's and j's frames (B, 2) and i's edge
        normal (B,), points as complex numbers x + iy; rebuilt when a bond is made or let go."""
        items = [(k, a, self.bond_normals[k]) for k, a in self.bonds.items()]
        old = self._bond_cache
        if old is not None and len(old[0]) == len(items) and all(
                k0 == k1 and a0 is a1 and n0 is n1 for (k0, a0, n0), (k1, a1, n1) in zip(old[0], items)):
            return old[1]
        keys = [k for k, _, _ in items]
        ij = np.array(keys, dtype=int).reshape(-1, 2)
        A = np.array([a for _, a, _ in items]).reshape(-1, 2, 2, 2)  # (B, frame, anchor, xy)
        nl = np.array([n for _, _, n in items]).reshape(-1, 2)
        arrays = (ij[:, 0], ij[:, 1], A[:, 0, :, 0] + 1j * A[:, 0, :, 1], A[:, 1, :, 0] + 1j * A[:, 1, :, 1],
                  nl[:, 0] + 1j * nl[:, 1], keys)
        self._bond_cache = (items, arrays)
        return arrays

    def _bond_accelerations(self, q: np.ndarray, v: np.ndarray, out: np.ndarray, rot: np.ndarray | None = None
                            ) -> None:
        """The bonds' accelerations, every bond at once, into ``out``; bonds stretched past
        ``bond_strength`` or slid past ``bond_slide`` are let go (and exert nothing).
        Vectors are complex numbers x + iy; ``rot`` is ``exp(i theta)`` of every triangle."""
        cfg = self.config
        i, j, ai, aj, nl, keys = self._bond_arrays()
        if rot is None:
            rot = np.cos(q[:, 2]) + 1j * np.sin(q[:, 2])
        qc = q[:, 0] + 1j * q[:, 1]
        vc = v[:, 0] + 1j * v[:, 1]
        jw = 1j * v[:, 2]
        ri = rot[i, None] * ai  # (B, 2): anchors relative to the centroids, world
        rj = rot[j, None] * aj
        dp = (rj + qc[j, None]) - (ri + qc[i, None])
        dv = (vc[j, None] + jw[j, None] * rj) - (vc[i, None] + jw[i, None] * ri)
        nn = (rot[i] * nl)[:, None]  # i's edge normal, world
        tt = 1j * nn
        gap = (dp * nn.conjugate()).real  # (B, 2)
        slide = (dp * tt.conjugate()).real
        broken = (np.abs(cfg.bond_stiffness * gap).max(axis=1) > cfg.bond_strength) | (
            np.abs(slide).max(axis=1) > cfg.bond_slide)
        if broken.any():
            for b in np.flatnonzero(broken):
                del self.bonds[keys[b]]
                self.broken += 1
            keep = ~broken
            i, j, ri, rj, gap, dv, nn, tt = i[keep], j[keep], ri[keep], rj[keep], gap[keep], dv[keep], nn[keep], tt[keep]
            dp = dp[keep]
        # the meniscus holds the edges together and flush; along the edge it only drags
        F = ((cfg.bond_stiffness * gap + cfg.bond_damping * (dv * nn.conjugate()).real) * nn
             + (cfg.bond_shear_damping * (dv * tt.conjugate()).real) * tt)
        # F on i and -F on j act at the same point, midway between the two anchors: applied at
        # each body's own anchor, the pair would feel a couple (anchors slid apart along the
        # edge times the normal force) that no real meniscus exerts, and a bonded ring spun
        mid = 0.5 * dp
        Fs = F.sum(axis=1)
        np.add.at(out[:, 0], i, Fs.real)
        np.add.at(out[:, 1], i, Fs.imag)
        np.add.at(out[:, 0], j, -Fs.real)
        np.add.at(out[:, 1], j, -Fs.imag)
        np.add.at(out[:, 2], i, ((ri + mid).conjugate() * F).imag.sum(axis=1) / self.rho2)
        np.add.at(out[:, 2], j, -((rj - mid).conjugate() * F).imag.sum(axis=1) / self.rho2)

    def accelerations(self, q: np.ndarray, v: np.ndarray, pairs: np.ndarray | None = None) -> np.ndarray:
        """Contact and adhesion accelerations ``[ax, ay, alpha]`` (n, 3).

        Every close pair at once (K pairs, M samples, 3 edges), plane vectors as complex
        numbers ``x + iy`` (a rotation is a product, a dot product ``Re(a conj(b))``, a cross
        product ``Im(conj(a) b)``), the world geometry of every triangle from one product;
        equal to :meth:`accelerations_reference` up to rounding, with the same side effects
        (:attr:`last_penetration`, the deep pairs :meth:`project` moves, bonds let go).
        """
        cfg = self.config
        n = q.shape[0]
        out = np.zeros((n, 3))
        P = self.pairs(q) if pairs is None else pairs
        self.last_penetration = 0.0
        self._deep = []
        rot = np.cos(q[:, 2]) + 1j * np.sin(q[:, 2])
        if self.bonds:
            self._bond_accelerations(q, v, out, rot)
        K = len(P)
        if K == 0:
            return out
        I, J = P[:, 0], P[:, 1]
        M = self.S.shape[0]
        qc = q[:, 0] + 1j * q[:, 1]
        W = rot[:, None] * self._local_c  # (n, 2 M + 6): samples, vertices, edge normals, own-edge normals
        W[:, :M + 3] += qc[:, None]  # samples and vertices are points
        WI, WJ = W[I], W[J]
        X = WI[:, :M]  # (K, M) samples of the first of each pair
        A = WJ[:, M:M + 3]  # (K, 3) vertices of the second
        Nn = WJ[:, M + 3:M + 6]  # and its outward normals
        PA = X[:, :, None] - A[:, None, :]  # (K, M, 3)
        D = (PA * Nn.conjugate()[:, None, :]).real  # signed distances to j's lines
        dmax = np.maximum(np.maximum(D[..., 0], D[..., 1]), D[..., 2])  # (K, M): < 0 inside j
        inside = dmax < 0
        any_inside = bool(inside.any())
        welded = None
        if self.bonds:  # a welded pair is held by its bond, not by the attraction any more
            welded = np.array([(min(a, b), max(a, b)) in self.bonds for a, b in zip(I.tolist(), J.tolist())])
        if not any_inside:
            # outside a convex polygon the distance to it is at least every signed distance to
            # its edge lines: with no sample inside and none within the attraction's range (of
            # a pair not welded) no sample feels anything
            cand = dmax < cfg.adhesion_range
            if welded is not None:
                cand &= ~welded[:, None]
            if cfg.adhesion <= 0 or not cand.any():
                return out
        # relative velocity of the sample point (i's material point minus j's)
        ri = X - qc[I, None]
        rj = X - qc[J, None]
        vc = v[:, 0] + 1j * v[:, 1]
        jw = 1j * v[:, 2]
        vrel = (vc[I, None] + jw[I, None] * ri) - (vc[J, None] + jw[J, None] * rj)
        F = np.zeros((K, M), complex)
        near_contact = inside.copy()
        rows = np.arange(K)[:, None]
        if any_inside:
            ni = Nn[rows, np.argmax(D, axis=2)]  # (K, M)
            pen = np.where(inside, -dmax, 0.0)
            f = np.where(inside, np.maximum(cfg.stiffness * pen - cfg.damping * (vrel * ni.conjugate()).real, 0.0),
                         0.0)
            F += f * ni
            self.last_penetration = float(pen.max())
            deep = pen.max(axis=1) > cfg.max_penetration
            for k in np.flatnonzero(deep):
                m = int(np.argmax(pen[k]))
                self._deep.append((int(I[k]), int(J[k]), float(pen[k, m]), np.array([ni[k, m].real, ni[k, m].imag])))
        if cfg.adhesion > 0:
            # distance and parameter to each of j's edges (segments)
            AB = (WJ[:, self._next] - A)[:, None, :]  # (K, 1, 3)
            t = (PA * AB.conjugate()).real / (AB.real * AB.real + AB.imag * AB.imag)
            dist = np.abs(PA - np.minimum(np.maximum(t, 0.0), 1.0) * AB)  # (K, M, 3) to the foot on each segment
            e = np.argmin(dist, axis=2)
            mm = self._cols
            d = dist[rows, mm, e]
            te = t[rows, mm, e]
            ne = Nn[rows, e]
            own = WI[:, M + 6:]  # normal of the sample's own edge
            att = ((own * ne.conjugate()).real < -np.cos(cfg.facing_angle)) & (d < cfg.adhesion_range)
            att &= (te > 0) & (te < 1)
            att &= ~inside
            if welded is not None:
                att &= ~welded[:, None]
            F -= np.where(att, (0.5 * cfg.adhesion) * self.w[None, :] * (1 - d / cfg.adhesion_range), 0.0) * ne
            near_contact |= att & (d < 0.5 * cfg.adhesion_range)
            if cfg.friction > 0 and near_contact.any():
                nn = np.where(inside, ni, ne) if any_inside else ne
                vt = vrel - (vrel * nn.conjugate()).real * nn
                F -= np.where(near_contact, (0.5 * cfg.friction) * self.w[None, :], 0.0) * vt
        # F acts on i at X, -F on j at X
        Fs = np.add.reduce(F, axis=1)
        ti = np.add.reduce((ri.conjugate() * F).imag, axis=1) / self.rho2
        tj = np.add.reduce((rj.conjugate() * F).imag, axis=1) / self.rho2
        np.add.at(out[:, 0], I, Fs.real)
        np.add.at(out[:, 1], I, Fs.imag)
        np.add.at(out[:, 2], I, ti)
        np.add.at(out[:, 0], J, -Fs.real)
        np.add.at(out[:, 1], J, -Fs.imag)
        np.add.at(out[:, 2], J, -tj)
        return out

    def accelerations_reference(self, q: np.ndarray, v: np.ndarray, pairs: np.ndarray | None = None) -> np.ndarray:
        """:meth:`accelerations` as first written, on (K, M, 2) arrays with einsum and
        take_along_axis (the reference the tests compare it with; same side effects)."""
        cfg = self.config
        n = q.shape[0]
        out = np.zeros((n, 3))
        P = self.pairs_reference(q) if pairs is None else pairs
        self.last_penetration = 0.0
        self._deep = []
        if self.bonds:
            self._bond_accelerations_reference(q, v, out)
        if len(P) == 0:
            return out
        V, N, S = self.world(q)
        I, J = P[:, 0], P[:, 1]
        X = S[I]  # (K, M, 2) sample points of the first of each pair
        Vj, Nj = V[J], N[J]  # (K, 3, 2)
        D = np.einsum("kmlj,klj->kml", X[:, :, None, :] - Vj[:, None, :, :], Nj)  # signed distances to j's lines
        dmax = D.max(axis=2)  # (K, M): < 0 inside j
        inside = dmax < 0
        # relative velocity of the sample point (i's material point minus j's)
        ri = X - q[I][:, None, :2]
        rj = X - q[J][:, None, :2]
        vi = v[I][:, None, :2] + v[I][:, None, 2:3] * np.stack([-ri[..., 1], ri[..., 0]], -1)
        vj = v[J][:, None, :2] + v[J][:, None, 2:3] * np.stack([-rj[..., 1], rj[..., 0]], -1)
        vrel = vi - vj
        F = np.zeros_like(X)
        near_contact = inside.copy()
        if inside.any():
            k_in = np.argmax(D, axis=2)
            n_in = np.take_along_axis(Nj, k_in[..., None].repeat(2, -1), axis=1)  # (K, M, 2)
            pen = np.where(inside, -dmax, 0.0)
            vn = np.einsum("kmj,kmj->km", vrel, n_in)
            f = np.where(inside, np.maximum(cfg.stiffness * pen - cfg.damping * vn, 0.0), 0.0)
            F += f[..., None] * n_in
            self.last_penetration = float(pen.max())
            deep = pen.max(axis=1) > cfg.max_penetration
            for k in np.flatnonzero(deep):
                m = int(np.argmax(pen[k]))
                self._deep.append((int(I[k]), int(J[k]), float(pen[k, m]), n_in[k, m].copy()))
        if cfg.adhesion > 0:
            # distance and parameter to each of j's edges (segments)
            A = Vj[:, None, :, :]  # (K, 1, 3, 2)
            B = np.roll(Vj, -1, axis=1)[:, None, :, :]
            AB = B - A
            t = np.einsum("kmlj,kmlj->kml", X[:, :, None, :] - A, AB) / np.einsum("kmlj,kmlj->kml", AB, AB)
            foot = A + np.clip(t, 0, 1)[..., None] * AB
            dist = np.linalg.norm(X[:, :, None, :] - foot, axis=3)  # (K, M, 3)
            e = np.argmin(dist, axis=2)
            d = np.take_along_axis(dist, e[..., None], 2)[..., 0]
            te = np.take_along_axis(t, e[..., None], 2)[..., 0]
            ne = np.take_along_axis(Nj, e[..., None].repeat(2, -1), axis=1)
            own = N[I][:, self.edge, :]  # (K, M, 2) normal of the sample's own edge
            facing = np.einsum("kmj,kmj->km", own, ne) < -np.cos(cfg.facing_angle)
            att = (~inside) & facing & (te > 0) & (te < 1) & (d < cfg.adhesion_range)
            if self.bonds:  # a welded pair is held by its bond, not by the attraction any more
                welded = np.array([(min(a, b), max(a, b)) in self.bonds for a, b in zip(I, J)])
                att &= ~welded[:, None]
            mag = np.where(att, 0.5 * cfg.adhesion * self.w[None, :] * (1 - d / cfg.adhesion_range), 0.0)
            F -= mag[..., None] * ne
            near_contact |= att & (d < 0.5 * cfg.adhesion_range)
            if cfg.friction > 0 and near_contact.any():
                nn = np.where(inside[..., None], 0.0, ne)
                if inside.any():
                    nn = np.where(inside[..., None], n_in, nn)
                vt = vrel - np.einsum("kmj,kmj->km", vrel, nn)[..., None] * nn
                F -= np.where(near_contact, 0.5 * cfg.friction * self.w[None, :], 0.0)[..., None] * vt
        # F acts on i at X, -F on j at X
        torque_i = ri[..., 0] * F[..., 1] - ri[..., 1] * F[..., 0]
        torque_j = rj[..., 0] * F[..., 1] - rj[..., 1] * F[..., 0]
        np.add.at(out[:, 0], I, F[..., 0].sum(1))
        np.add.at(out[:, 1], I, F[..., 1].sum(1))
        np.add.at(out[:, 2], I, torque_i.sum(1) / self.rho2)
        np.add.at(out[:, 0], J, -F[..., 0].sum(1))
        np.add.at(out[:, 1], J, -F[..., 1].sum(1))
        np.add.at(out[:, 2], J, -torque_j.sum(1) / self.rho2)
        return out
