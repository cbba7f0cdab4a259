"""Planar triangles (thesis 5.1): geometry, the three pseudo-force / pseudo-torque models and
the lookup table the controllers choose high-pressure points from.

A high-pressure point p acts on a mass element at m like a repulsive charge: the element is
pushed along ``(m - p) / |m - p|^3`` (5.3), and the torque about the centroid H is
``det[m - H, (m - p) / |m - p|^3]``. With the amplitude above the dead zone set to one, the
integrals over the triangle give the pseudo-force ``f`` and pseudo-torque ``tau`` (5.4-5.7).
All lengths in metres; ``f`` is dimensionless, ``tau`` in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

from ..errors import ConfigError

__all__ = ["Triangle", "ForceModel", "pseudo_force", "LookupTable", "rotation"]

ForceModel = Literal["volume", "edges", "closest"]


def rotation(theta: float | np.ndarray) -> np.ndarray:
    """2 x 2 rotation matrix (or a stack of them)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]]) if np.ndim(theta) == 0 else np.stack(
        [np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


@dataclass(frozen=True)
class Triangle:
    """An isosceles triangle EFG with base EF of length ``base`` and height ``height``.

    In its own frame the centroid H is the origin and the apex G lies on +x, so the
    orientation is the angle of the vector H -> G (the thesis's convention).

    The defaults, 30 mm base and 35 mm height, are large against the focal spot of the
    16 x 16 array (about one wavelength, 8.6 mm across): a focus beside one edge then pushes
    that edge rather than the whole object, which is what gives a high-pressure point a
    lever arm for torque. (The 2019 rig's 5 x 7.5 mm triangle is smaller than the focus; a
    20 x 25 mm one, tried first, could not turn fast enough for the orbit of figure 5.6 in
    the simulated rig: docs/triangles.md.)
    """

    base: float = 0.030
    height: float = 0.035

    def __post_init__(self) -> None:
        if not (0 < self.base < 0.1 and 0 < self.height < 0.1):
            raise ConfigError(f"triangle base and height must be in (0, 100 mm), got {self.base}, {self.height}")

    @cached_property
    def vertices(self) -> np.ndarray:
        """E, F (the base) and G (the apex), (3, 2), centroid at the origin."""
        h, l = self.height, self.base
        return np.array([[-h / 3, -l / 2], [-h / 3, l / 2], [2 * h / 3, 0.0]])

    @property
    def area(self) -> float:
        return 0.5 * self.base * self.height

    def world_vertices(self, x: float, y: float, theta: float) -> np.ndarray:
        """The vertices (3, 2) in the world for the triangle at (x, y, theta): one row of
        :meth:`world_vertices_many`, bit for bit."""
        return self.world_vertices_many(np.array([[x, y, theta]], float))[0]

    def outlines_many(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World vertices (n, 3, 2) and unit outward edge normals (n, 3, 2), edge k from vertex k
        to k + 1, for poses (n, 3): elementwise as :meth:`world_vertices` and
        :func:`~acouman.geometry.outward_normals`."""
        V = self.world_vertices_many(poses)
        d = V[:, (1, 2, 0)] - V
        d /= np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)[..., None]
        N = np.stack([d[..., 1], -d[..., 0]], axis=-1)
        return V, (N if self._ccw else -N)  # a rotation keeps the outline's orientation

    def world_vertices_many(self, poses: np.ndarray) -> np.ndarray:
        """The vertices (n, 3, 2) in the world for poses (n, 3), written out elementwise (a
        matrix product may fuse multiplies and adds, which would make one pose's vertices
        depend on how many are computed at once)."""
        poses = np.asarray(poses, float).reshape(-1, 3)
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        vx, vy = self.vertices[None, :, 0], self.vertices[None, :, 1]
        V = np.empty((poses.shape[0], 3, 2))
        V[..., 0] = vx * c - vy * s + poses[:, 0, None]
        V[..., 1] = vx * s + vy * c + poses[:, 1, None]
        return V

    def contains(self, p: np.ndarray) -> np.ndarray:
        """Which points (n, 2), in the triangle's frame, lie inside."""
        p = np.atleast_2d(p)
        V = self.vertices
        inside = np.ones(p.shape[0], bool)
        for i in range(3):
            a, b = V[i], V[(i + 1) % 3]
            cross = (b[0] - a[0]) * (p[:, 1] - a[1]) - (b[1] - a[1]) * (p[:, 0] - a[0])
            inside &= cross >= 0 if self._ccw else cross <= 0
        return inside

    @cached_property
    def _ccw(self) -> bool:
        V = self.vertices
        return bool((V[1, 0] - V[0, 0]) * (V[2, 1] - V[0, 1]) - (V[1, 1] - V[0, 1]) * (V[2, 0] - V[0, 0]) > 0)

    def edges(self) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(start, end, outward unit normal) of EF, FG, GE."""
        V = self.vertices
        out = []
        for i in range(3):
            a, b = V[i], V[(i + 1) % 3]
            t = (b - a) / np.linalg.norm(b - a)
            n = np.array([t[1], -t[0]]) if self._ccw else np.array([-t[1], t[0]])
            out.append((a, b, n))
        return out

    def closest_point(self, p: np.ndarray) -> np.ndarray:
        """The point of the triangle's perimeter (or interior) closest to p (2,)."""
        if self.contains(p)[0]:
            return np.asarray(p, float)
        best, dbest = None, np.inf
        for a, b, _ in self.edges():
            t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
            q = a + t * (b - a)
            d = np.linalg.norm(p - q)
            if d < dbest:
                best, dbest = q, d
        return best


def _gauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1), 0.5 * w


def pseudo_force(tri: Triangle, points: np.ndarray, model: ForceModel = "volume", order: int = 48) -> np.ndarray:
    """Pseudo-force and pseudo-torque (fx, fy, tau) of high-pressure points (n, 2) on the
    triangle at the origin with orientation 0.

    ``volume`` integrates over the area (5.5) with a Duffy-mapped Gauss-Legendre rule of
    ``order`` x ``order`` nodes (spectrally accurate for points outside the triangle);
    ``edges`` integrates along the edges exposed to the point (5.6), in the edge parameter
    rho as the thesis writes it; ``closest`` uses the nearest point of the triangle (5.7).
    """
    pts = np.atleast_2d(np.asarray(points, float))
    out = np.zeros((pts.shape[0], 3))
    if model == "volume":
        u, wu = _gauss(order)
        E, F, G = tri.vertices
        U, Vv = np.meshgrid(u, u, indexing="ij")
        W = np.outer(wu, wu) * U * 2 * tri.area  # Duffy Jacobian 2 A u
        m = E + U[..., None] * (F - E) + (U * Vv)[..., None] * (G - F)  # (o, o, 2)
        m, W = m.reshape(-1, 2), W.reshape(-1)
        for k, p in enumerate(pts):
            r = m - p
            inv3 = 1.0 / np.linalg.norm(r, axis=1) ** 3
            fvec = r * inv3[:, None]
            out[k, :2] = W @ fvec
            out[k, 2] = W @ (m[:, 0] * fvec[:, 1] - m[:, 1] * fvec[:, 0])
        return out
    if model == "edges":
        rho, w = _gauss(order)
        for k, p in enumerate(pts):
            for a, b, n in tri.edges():
                if np.dot(p - a, n) <= 0:  # the point is not on this edge's outer side
                    continue
                m = a + rho[:, None] * (b - a)
                r = m - p
                fvec = r / np.linalg.norm(r, axis=1)[:, None] ** 3
                out[k, :2] += w @ fvec
                out[k, 2] += w @ (m[:, 0] * fvec[:, 1] - m[:, 1] * fvec[:, 0])
        return out
    if model == "closest":
        for k, p in enumerate(pts):
            m = tri.closest_point(p)
            r = m - p
            d = np.linalg.norm(r)
            if d < 1e-12:
                continue
            fvec = r / d**3
            out[k] = [fvec[0], fvec[1], m[0] * fvec[1] - m[1] * fvec[0]]
        return out
    raise ConfigError(f"unknown force model {model!r}; use volume, edges or closest")


@dataclass
class LookupTable:
    """m high-pressure points evenly spaced around the triangle and their (fx, fy, tau) (5.13).

    The points lie on the triangle's outline offset outwards by ``offset`` (rounded at the
    corners), in the triangle's own frame.
    """

    triangle: Triangle = field(default_factory=Triangle)
    m: int = 300
    offset: float = 0.004
    model: ForceModel = "volume"

    def __post_init__(self) -> None:
        if self.m < 3:
            raise ConfigError("a lookup table needs at least 3 points")
        if not 0 < self.offset < 0.05:
            raise ConfigError("the offset of the table's points must be in (0, 50 mm)")
        self.points = self._outline()
        self.values = pseudo_force(self.triangle, self.points, self.model)  # (m, 3)

    def _outline(self) -> np.ndarray:
        # a dense offset outline (edges shifted out, joined by arcs), then resampled by arc length
        segs = []
        edges = self.triangle.edges()
        for i, (a, b, n) in enumerate(edges):
            segs.append(np.linspace(a + self.offset * n, b + self.offset * n, 400, endpoint=False))
            n2 = edges[(i + 1) % 3][2]
            a1, a2 = np.arctan2(n[1], n[0]), np.arctan2(n2[1], n2[0])
            da = (a2 - a1 + np.pi) % (2 * np.pi) - np.pi
            ang = a1 + da * np.linspace(0, 1, 100, endpoint=False)
            segs.append(b + self.offset * np.column_stack([np.cos(ang), np.sin(ang)]))
        curve = np.vstack(segs)
        closed = np.vstack([curve, curve[:1]])
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
        t = np.linspace(0, s[-1], self.m, endpoint=False)
        return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])

    def world(self, x: float, y: float, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """Points (m, 2) and world-frame (fx, fy, tau) (m, 3) for a triangle at (x, y, theta):
        one object of :meth:`world_many`, bit for bit."""
        pts, f = self.world_many(np.array([[x, y, theta]], float))
        return pts[0], f[0]

    def world_many(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (n, m, 2) and world-frame (fx, fy, tau) (n, m, 3) for triangles at poses
        (n, 3), written out elementwise (the same numbers whatever n)."""
        poses = np.asarray(poses, float).reshape(-1, 3)
        c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
        px, py = self.points[None, :, 0], self.points[None, :, 1]
        fx, fy = self.values[None, :, 0], self.values[None, :, 1]
        n, m = poses.shape[0], self.points.shape[0]
        pts = np.empty((n, m, 2))
        pts[..., 0] = px * c - py * s + poses[:, 0, None]
        pts[..., 1] = px * s + py * c + poses[:, 1, None]
        f = np.empty((n, m, 3))
        f[..., 0] = fx * c - fy * s
        f[..., 1] = fx * s + fy * c
        f[..., 2] = self.values[None, :, 2]
        return pts, f

    def point(self, x: float, y: float, theta: float, k: int) -> np.ndarray:
        """Point ``k`` (2,) in the world for a triangle at (x, y, theta)."""
        c, s = np.cos(theta), np.sin(theta)
        px, py = self.points[k]
        return np.array([x + c * px - s * py, y + s * px + c * py])
