"""Plane geometry of convex polygons (triangles here): separation, overlap and touching edges.

Vertices are (k, 2) arrays in metres, in either orientation. Used by formations (which edges
touch, whether goals overlap) and by the simulated rig's contacts.
"""

from __future__ import annotations

import numpy as np

__all__ = ["outward_normals", "signed_distance", "separation", "separation_axis", "touching_edges",
           "point_segment_distance", "gyration2", "convex_hull", "separations"]


_NEXT: dict[int, np.ndarray] = {}


def _next(k: int) -> np.ndarray:
    """Indices of each vertex's successor, 1..k-1, 0 (``np.roll(V, -1, axis=0)`` as a gather)."""
    nxt = _NEXT.get(k)
    if nxt is None:
        nxt = _NEXT[k] = np.r_[1:k, 0]
    return nxt


def _ccw(V: np.ndarray) -> bool:
    x, y = V[:, 0], V[:, 1]
    nxt = _next(V.shape[0])
    return bool(np.sum(x * y[nxt] - x[nxt] * y) > 0)


def outward_normals(V: np.ndarray) -> np.ndarray:
    """Unit outward normals (k, 2) of the edges V[i] -> V[i + 1]."""
    V = np.asarray(V, float)
    d = V[_next(V.shape[0])] - V
    d /= np.sqrt(np.add.reduce(d * d, axis=1))[:, None]  # np.linalg.norm(d, axis=1), without its overhead
    n = np.empty_like(d)
    n[:, 0] = d[:, 1]
    n[:, 1] = -d[:, 0]
    return n if _ccw(V) else -n


def signed_distance(points: np.ndarray, V: np.ndarray) -> np.ndarray:
    """The largest signed distance of each point (k, 2) to the edge lines of the convex polygon
    V: negative inside (minus the depth to the nearest edge), positive outside (a lower bound
    of the distance, exact beside an edge)."""
    P = np.atleast_2d(np.asarray(points, float))
    V = np.asarray(V, float)
    return np.max(np.einsum("mkj,kj->mk", P[:, None, :] - V[None], outward_normals(V)), axis=1)


def gyration2(V: np.ndarray) -> float:
    """I / m (m^2) of a uniform triangle with vertices ``V`` (3, 2) about its centroid: the
    sum of its squared sides over 36."""
    V = np.asarray(V, float)
    L = np.linalg.norm(np.roll(V, -1, axis=0) - V, axis=1)
    return float(np.sum(L**2)) / 36.0


def separation(A: np.ndarray, B: np.ndarray) -> float:
    """Signed separation of two convex polygons by the separating-axis test (m).

    Positive: the polygons are apart (a lower bound of their distance, exact when the closest
    features are a vertex and an edge). Negative: they overlap, and minus the value is the
    shortest translation that separates them.
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    best = -np.inf
    for P, Q in ((A, B), (B, A)):
        for v, n in zip(P, outward_normals(P)):
            # (Q - v) . n written out: the same rounding as the planner's all-pairs form (a
            # matrix product may fuse the multiply and the add)
            best = max(best, float(np.min((Q[:, 0] - v[0]) * n[0] + (Q[:, 1] - v[1]) * n[1])))
    return best


def convex_hull(points: np.ndarray) -> np.ndarray:
    """The convex hull (k, 2) of ``points`` (m, 2, at least three not on one line),
    counter-clockwise from the lowest-x (then lowest-y) vertex, without collinear points
    (Qhull, through scipy)."""
    from scipy.spatial import ConvexHull

    P = np.asarray(points, float)
    H = P[ConvexHull(P).vertices]  # counter-clockwise in 2-D
    return np.roll(H, -int(np.lexsort((H[:, 1], H[:, 0]))[0]), axis=0)


def separations(P: np.ndarray, V: np.ndarray, N: np.ndarray) -> np.ndarray:
    """:func:`separation` of the convex polygon P (m, 2) from each of many polygons V (k, q, 2)
    with unit outward normals N (k, q, 2), at once (k,)."""
    P = np.asarray(P, float)
    NP = outward_normals(P)  # (m, 2)
    # P's axes: for each edge of P the least of V's vertices along its normal
    d = V[:, None, :, :] - P[None, :, None, :]  # (k, edge of P, vertex of V, 2)
    s1 = np.max(np.min(d[..., 0] * NP[None, :, None, 0] + d[..., 1] * NP[None, :, None, 1], axis=2), axis=1)
    # V's axes: for each edge of V the least of P's vertices along its normal
    e = P[None, None, :, :] - V[:, :, None, :]  # (k, edge of V, vertex of P, 2)
    s2 = np.max(np.min(e[..., 0] * N[:, :, None, 0] + e[..., 1] * N[:, :, None, 1], axis=2), axis=1)
    return np.maximum(s1, s2)


def separation_axis(A: np.ndarray, B: np.ndarray) -> tuple[float, np.ndarray]:
    """:func:`separation` and its axis: the unit vector along which B lies from A (moving B
    along it by minus the separation, when negative, separates them)."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    best, axis = -np.inf, np.zeros(2)
    for P, Q, sign in ((A, B, 1.0), (B, A, -1.0)):
        for v, n in zip(P, outward_normals(P)):
            s = float(np.min((Q - v) @ n))
            if s > best:
                best, axis = s, sign * n
    return best, axis


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Distance from p to the segment ab and the parameter in [0, 1] of the closest point."""
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab))), t


def touching_edges(A: np.ndarray, B: np.ndarray, tolerance: float, angle_tolerance: float = np.radians(3.0)
                   ) -> list[tuple[int, int, float]]:
    """Edges of A and B that touch: anti-parallel within ``angle_tolerance`` (rad), on lines at
    most ``tolerance`` apart, and overlapping along their length by more than ``tolerance``.

    Returns (edge of A, edge of B, length of the common part) for each touching pair; edge i
    runs from vertex i to vertex i + 1.
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    nA, nB = outward_normals(A), outward_normals(B)
    out = []
    for i in range(len(A)):
        a0, a1 = A[i], A[(i + 1) % len(A)]
        for j in range(len(B)):
            if nA[i] @ nB[j] > -np.cos(angle_tolerance):
                continue
            b0, b1 = B[j], B[(j + 1) % len(B)]
            # both of B's ends lie within tolerance of A's edge line, and vice versa
            if max(abs((b0 - a0) @ nA[i]), abs((b1 - a0) @ nA[i])) > tolerance:
                continue
            if max(abs((a0 - b0) @ nB[j]), abs((a1 - b0) @ nB[j])) > tolerance:
                continue
            t = (a1 - a0) / np.linalg.norm(a1 - a0)
            s = sorted([(b0 - a0) @ t, (b1 - a0) @ t])
            common = min(s[1], float(np.linalg.norm(a1 - a0))) - max(s[0], 0.0)
            if common > tolerance:
                out.append((i, j, float(common)))
    return out
