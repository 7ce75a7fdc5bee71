"""Signed distance between convex shapes, compiled: GJK when apart, EPA when penetrating.

Why our own: the flat links' gaps and contact detection ask for the distance between links
and the object every step. Through pydrake, a box against the bottle's 288-vertex hull cost
12–25 µs a pair, most of it in EPA; here one compiled call answers every pair of a query.

A shape is the convex hull of its vertices inflated by a radius: a box is its 8 corners, a
sphere its centre, a capsule its segment, a mesh (``Convex``, or ``Mesh``, which Drake's pair
queries also take as its hull) its convex hull. A support point of a hull of many vertices is
found by hill-climbing along its edges, which on a convex polytope ends at the maximum. Other
shapes are not supported (``convex_set`` returns None). A pair whose cores penetrate without
volume (two coincident sphere centres, say) reports failure, and the caller asks Drake.

A pair (A, B): the signed distance d (m, negative when penetrating), witness points a on A
and b on B, and the unit normal n outward from A towards B, with b − a = d n.
"""

from __future__ import annotations

import dataclasses as dc

import numba
import numpy as np
from pydrake.geometry import Box, Capsule, Convex, Mesh, Sphere
from pydrake.math import RigidTransform

# Hulls of at most this many vertices are scanned; larger ones are hill-climbed.
_SCAN_LIMIT = 32
# Convergence of GJK and EPA: upper minus lower bound of the distance (m), relative to 1 + |d|.
_TOLERANCE = 1e-10
_MAX_ITERATIONS = 128
_MAX_POLYTOPE = 128  # EPA's vertices
_MAX_FACES = 2 * _MAX_POLYTOPE

COMPUTED, CULLED, FAILED = 0, 1, 2  # status of a pair
# The 26 directions of a cube's faces, edges and corners.
_SEED_DIRECTIONS = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)
                             if (x, y, z) != (0, 0, 0)], dtype=float)
_SEED_DIRECTIONS /= np.linalg.norm(_SEED_DIRECTIONS, axis=1)[:, None]


@dc.dataclass(frozen=True)
class ConvexSet:
    """A convex shape: the hull of ``vertices`` (V, 3), in its body's frame, inflated by
    ``radius`` (m). ``neighbours[i]`` are the vertices joined to vertex i by a hull edge
    (empty for sets small enough to scan)."""

    vertices: np.ndarray
    radius: float
    neighbours: tuple[tuple[int, ...], ...]


def convex_set(shape, X_BG: RigidTransform) -> ConvexSet | None:
    """The ConvexSet of a Drake shape posed at X_BG in its body B, or None if unsupported."""
    R, p = X_BG.rotation().matrix(), X_BG.translation()
    if isinstance(shape, Box):
        half = np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        return ConvexSet(corners * half @ R.T + p, 0.0, ())
    if isinstance(shape, Sphere):
        return ConvexSet(p[None, :].copy(), shape.radius(), ())
    if isinstance(shape, Capsule):
        ends = np.array([[0.0, 0.0, -shape.length() / 2.0], [0.0, 0.0, shape.length() / 2.0]])
        return ConvexSet(ends @ R.T + p, shape.radius(), ())
    if isinstance(shape, Convex | Mesh):
        hull = shape.GetConvexHull()
        vertices = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
        if len(vertices) <= _SCAN_LIMIT:
            return ConvexSet(vertices @ R.T + p, 0.0, ())
        neighbours = [set() for _ in vertices]
        data, k = hull.face_data(), 0
        while k < len(data):
            face = data[k + 1: k + 1 + data[k]]
            for i, j in zip(face, face[1:] + face[:1], strict=True):
                neighbours[i].add(j)
                neighbours[j].add(i)
            k += data[k] + 1
        return ConvexSet(vertices @ R.T + p, 0.0, tuple(tuple(sorted(n)) for n in neighbours))
    return None


class ShapeTable:
    """ConvexSets packed for the compiled query: set s owns the vertices
    ``start[s]:start[s + 1]``; vertex i's neighbours are
    ``adjacency[adjacency_start[i]:adjacency_start[i + 1]]`` (indices into all vertices)."""

    def __init__(self, sets: list[ConvexSet]):
        counts = [len(s.vertices) for s in sets]
        self.start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.vertices = np.ascontiguousarray(np.concatenate([s.vertices for s in sets]))
        self.radius = np.array([s.radius for s in sets])
        adjacency, adjacency_start = [], [0]
        for offset, convex, count in zip(self.start, sets, counts, strict=False):
            for i in range(count):
                if convex.neighbours:
                    adjacency.extend(int(offset) + j for j in convex.neighbours[i])
                adjacency_start.append(len(adjacency))
        self.adjacency = np.array(adjacency, dtype=np.int64)
        self.adjacency_start = np.array(adjacency_start, dtype=np.int64)
        # Bounding spheres (centre in the body frame, radius): far pairs are culled.
        self.centre = np.array([s.vertices.mean(axis=0) for s in sets])
        self.bound = np.array([np.linalg.norm(s.vertices - c, axis=1).max() + s.radius
                               for s, c in zip(sets, self.centre, strict=True)])
        # Where hill-climbing starts: each set's vertex farthest along each of _SEED_DIRECTIONS.
        self.seeds = np.array([int(offset) + np.argmax(s.vertices @ _SEED_DIRECTIONS.T, axis=0)
                               for offset, s in zip(self.start, sets, strict=False)],
                              dtype=np.int64).reshape(len(sets), len(_SEED_DIRECTIONS))

    def nearest(self, pairs: np.ndarray, asked: np.ndarray, R_PB: np.ndarray,
                p_PB: np.ndarray, max_distance: float):
        """Per group of set pairs, its nearest pair within ``max_distance``. The rows of
        ``pairs`` are (A, B, body of A, body of B, group); only the groups where the mask
        ``asked`` holds are computed. The bodies are posed in P by R_PB (b, 3, 3) and p_PB
        (b, 3).

        Returns, per group, the signed distance (inf where no pair is within
        ``max_distance``) and a, b and n (3,) in P; and per pair whether it failed (ask
        Drake: a failed pair may be nearer than its group's answer)."""
        return _nearest(self.vertices, self.start, self.radius, self.adjacency_start,
                        self.adjacency, self.centre, self.bound, self.seeds, _SEED_DIRECTIONS,
                        pairs, asked, R_PB, p_PB, float(max_distance))


@numba.njit(cache=True)
def _nearest(vertices, start, radius, adjacency_start, adjacency, centre, bound, seeds,
             seed_directions, pairs, asked, R_PB, p_PB, max_distance):
    groups = asked.shape[0]
    distance = np.full(groups, np.inf)
    a_P = np.zeros((groups, 3))
    b_P = np.zeros((groups, 3))
    n_P = np.zeros((groups, 3))
    failed = np.zeros(pairs.shape[0], dtype=np.bool_)
    work = _workspace()
    R_AB = np.empty((3, 3))
    p_AB = np.empty(3)
    dc_P = np.empty(3)
    out = np.empty(10)
    for i in range(pairs.shape[0]):
        sa, sb, ba, bb, group = pairs[i, 0], pairs[i, 1], pairs[i, 2], pairs[i, 3], pairs[i, 4]
        if not asked[group]:
            continue
        # Only a pair nearer than the group's nearest so far can change the answer.
        limit = min(max_distance, distance[group])
        RA, RB = R_PB[ba], R_PB[bb]
        # Centres in P, and their difference in A's frame (GJK's first direction).
        gap2 = 0.0
        for u in range(3):
            c_a = RA[u, 0] * centre[sa, 0] + RA[u, 1] * centre[sa, 1] + RA[u, 2] * centre[sa, 2]
            c_b = RB[u, 0] * centre[sb, 0] + RB[u, 1] * centre[sb, 1] + RB[u, 2] * centre[sb, 2]
            dc_P[u] = c_b + p_PB[bb, u] - c_a - p_PB[ba, u]
            gap2 += dc_P[u] ** 2
        if np.sqrt(gap2) - bound[sa] - bound[sb] > limit:
            continue
        # B in A's frame: R_AB = R_PAᵀ R_PB, p_AB = R_PAᵀ (p_PB − p_PA).
        for u in range(3):
            for v in range(3):
                R_AB[u, v] = RA[0, u] * RB[0, v] + RA[1, u] * RB[1, v] + RA[2, u] * RB[2, v]
            p_AB[u] = (RA[0, u] * (p_PB[bb, 0] - p_PB[ba, 0])
                       + RA[1, u] * (p_PB[bb, 1] - p_PB[ba, 1])
                       + RA[2, u] * (p_PB[bb, 2] - p_PB[ba, 2]))
        d0 = RA[0, 0] * dc_P[0] + RA[1, 0] * dc_P[1] + RA[2, 0] * dc_P[2]
        d1 = RA[0, 1] * dc_P[0] + RA[1, 1] * dc_P[1] + RA[2, 1] * dc_P[2]
        d2 = RA[0, 2] * dc_P[0] + RA[1, 2] * dc_P[1] + RA[2, 2] * dc_P[2]
        # Hill-climbing starts at the seeds nearest GJK's first direction.
        guesses = work[4]
        guesses[0] = _seed(seeds, seed_directions, sa, d0, d1, d2)
        guesses[1] = _seed(seeds, seed_directions, sb,
                           -(R_AB[0, 0] * d0 + R_AB[1, 0] * d1 + R_AB[2, 0] * d2),
                           -(R_AB[0, 1] * d0 + R_AB[1, 1] * d1 + R_AB[2, 1] * d2),
                           -(R_AB[0, 2] * d0 + R_AB[1, 2] * d1 + R_AB[2, 2] * d2))
        status = _signed_distance(vertices, start, adjacency_start, adjacency, sa, sb, R_AB,
                                  p_AB, d0, d1, d2, limit + radius[sa] + radius[sb], work, out)
        if status == FAILED:
            failed[i] = True
        d = out[0] - radius[sa] - radius[sb]
        if status != COMPUTED or d > limit or (d == limit and limit < max_distance):
            continue
        distance[group] = d
        for u in range(3):
            n_u = RA[u, 0] * out[7] + RA[u, 1] * out[8] + RA[u, 2] * out[9]
            n_P[group, u] = n_u
            a_P[group, u] = (RA[u, 0] * out[1] + RA[u, 1] * out[2] + RA[u, 2] * out[3]
                             + p_PB[ba, u] + radius[sa] * n_u)
            b_P[group, u] = (RA[u, 0] * out[4] + RA[u, 1] * out[5] + RA[u, 2] * out[6]
                             + p_PB[ba, u] - radius[sb] * n_u)
    return distance, a_P, b_P, n_P, failed


@numba.njit(cache=True)
def _workspace():
    """Scratch of one query, allocated once for all its pairs (a tuple, so that the kernels
    stay cacheable): the simplex or EPA polytope (points of A − B, and of A and B, in A's
    frame), the simplex's weights, the hill-climbing guesses, and EPA's faces (vertices,
    normal, offset, alive) and horizon edges."""
    return (np.empty((_MAX_POLYTOPE, 3)), np.empty((_MAX_POLYTOPE, 3)),
            np.empty((_MAX_POLYTOPE, 3)), np.zeros(4), np.empty(2, dtype=np.int64),
            np.empty((_MAX_FACES, 3), dtype=np.int64), np.empty((_MAX_FACES, 3)),
            np.empty(_MAX_FACES), np.zeros(_MAX_FACES, dtype=np.bool_),
            np.empty((3 * _MAX_FACES, 2), dtype=np.int64))


@numba.njit(cache=True, inline="always")
def _seed(seeds, seed_directions, s, d0, d1, d2):
    """The seed vertex of set s whose direction is nearest d."""
    best, best_value = 0, -np.inf
    for k in range(seed_directions.shape[0]):
        value = seed_directions[k, 0] * d0 + seed_directions[k, 1] * d1 + seed_directions[k, 2] * d2
        if value > best_value:
            best, best_value = k, value
    return seeds[s, best]


@numba.njit(cache=True, inline="always")
def _support_index(vertices, lo, hi, adjacency_start, adjacency, d0, d1, d2, guess):
    """A vertex of lo:hi farthest along d: a scan, or a climb from ``guess`` along edges."""
    if adjacency_start[hi] == adjacency_start[lo]:
        best, best_value = lo, -np.inf
        for i in range(lo, hi):
            value = vertices[i, 0] * d0 + vertices[i, 1] * d1 + vertices[i, 2] * d2
            if value > best_value:
                best, best_value = i, value
        return best
    i = guess if lo <= guess < hi else lo
    value = vertices[i, 0] * d0 + vertices[i, 1] * d1 + vertices[i, 2] * d2
    while True:
        step = -1
        for e in range(adjacency_start[i], adjacency_start[i + 1]):
            j = adjacency[e]
            v = vertices[j, 0] * d0 + vertices[j, 1] * d1 + vertices[j, 2] * d2
            if v > value:
                value, step = v, j
        if step < 0:
            return i
        i = step


@numba.njit(cache=True, inline="always")
def _support(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB, d0, d1, d2, W, WA,
             WB, guesses, row):
    """Writes the support point of A − B along d (A's frame), and its points of A and B, into
    row ``row`` of W, WA and WB; hill-climbing starts at and updates ``guesses``."""
    ia = _support_index(vertices, start[sa], start[sa + 1], adjacency_start, adjacency,
                        d0, d1, d2, guesses[0])
    # B's support along −d, d taken into B's frame.
    e0 = -(R_AB[0, 0] * d0 + R_AB[1, 0] * d1 + R_AB[2, 0] * d2)
    e1 = -(R_AB[0, 1] * d0 + R_AB[1, 1] * d1 + R_AB[2, 1] * d2)
    e2 = -(R_AB[0, 2] * d0 + R_AB[1, 2] * d1 + R_AB[2, 2] * d2)
    ib = _support_index(vertices, start[sb], start[sb + 1], adjacency_start, adjacency,
                        e0, e1, e2, guesses[1])
    guesses[0], guesses[1] = ia, ib
    for u in range(3):
        a = vertices[ia, u]
        b = (R_AB[u, 0] * vertices[ib, 0] + R_AB[u, 1] * vertices[ib, 1]
             + R_AB[u, 2] * vertices[ib, 2] + p_AB[u])
        WA[row, u] = a
        WB[row, u] = b
        W[row, u] = a - b


@numba.njit(cache=True, inline="always")
def _closest_in_triangle(W, i, j, k):
    """Barycentric weights of the point of triangle (W_i, W_j, W_k) nearest the origin, by
    its Voronoi regions (Ericson, Real-Time Collision Detection, 5.1.5)."""
    a0, a1, a2 = W[i, 0], W[i, 1], W[i, 2]
    ab0, ab1, ab2 = W[j, 0] - a0, W[j, 1] - a1, W[j, 2] - a2
    ac0, ac1, ac2 = W[k, 0] - a0, W[k, 1] - a1, W[k, 2] - a2
    d1 = -(ab0 * a0 + ab1 * a1 + ab2 * a2)
    d2 = -(ac0 * a0 + ac1 * a1 + ac2 * a2)
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    d3 = -(ab0 * W[j, 0] + ab1 * W[j, 1] + ab2 * W[j, 2])
    d4 = -(ac0 * W[j, 0] + ac1 * W[j, 1] + ac2 * W[j, 2])
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    d5 = -(ab0 * W[k, 0] + ab1 * W[k, 1] + ab2 * W[k, 2])
    d6 = -(ac0 * W[k, 0] + ac1 * W[k, 1] + ac2 * W[k, 2])
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    total = va + vb + vc
    if total <= 0.0:
        return 1.0, 0.0, 0.0  # degenerate: its edges answer in the next iteration
    v, w = vb / total, vc / total
    return 1.0 - v - w, v, w


@numba.njit(cache=True, inline="always")
def _norm2_of(W, members, weights, s):
    total = 0.0
    for u in range(3):
        x = 0.0
        for j in range(s):
            x += weights[j] * W[members[j], u]
        total += x * x
    return total


@numba.njit(cache=True, inline="always")
def _closest_in_simplex(W, count, weights):
    """The point of the simplex W[:count] (count ≤ 4) nearest the origin: writes its
    barycentric weights into ``weights`` (zero off the face that holds it) and returns
    whether the origin is inside the tetrahedron."""
    if count == 1:
        weights[0] = 1.0
        return False
    if count == 2:
        e0, e1, e2 = W[1, 0] - W[0, 0], W[1, 1] - W[0, 1], W[1, 2] - W[0, 2]
        length2 = e0 * e0 + e1 * e1 + e2 * e2
        t = 0.0 if length2 <= 0.0 else -(W[0, 0] * e0 + W[0, 1] * e1 + W[0, 2] * e2) / length2
        t = min(max(t, 0.0), 1.0)
        weights[0], weights[1] = 1.0 - t, t
        return False
    if count == 3:
        weights[0], weights[1], weights[2] = _closest_in_triangle(W, 0, 1, 2)
        return False
    # A tetrahedron: the nearest of the faces the origin lies outside of (a face of a flat
    # one counts as outside, so that it is never taken to hold the origin).
    best = np.inf
    inside = True
    faces = ((0, 1, 2, 3), (0, 1, 3, 2), (0, 2, 3, 1), (1, 2, 3, 0))
    members = np.empty(3, dtype=np.int64)
    face_weights = np.empty(3)
    for i, j, k, opposite in faces:
        e0, e1, e2 = W[j, 0] - W[i, 0], W[j, 1] - W[i, 1], W[j, 2] - W[i, 2]
        f0, f1, f2 = W[k, 0] - W[i, 0], W[k, 1] - W[i, 1], W[k, 2] - W[i, 2]
        n0, n1, n2 = e1 * f2 - e2 * f1, e2 * f0 - e0 * f2, e0 * f1 - e1 * f0
        side_origin = -(n0 * W[i, 0] + n1 * W[i, 1] + n2 * W[i, 2])
        side_opposite = (n0 * (W[opposite, 0] - W[i, 0]) + n1 * (W[opposite, 1] - W[i, 1])
                         + n2 * (W[opposite, 2] - W[i, 2]))
        if side_origin * side_opposite > 0.0:
            continue  # the origin is on the tetrahedron's side of this face
        inside = False
        face_weights[0], face_weights[1], face_weights[2] = _closest_in_triangle(W, i, j, k)
        members[0], members[1], members[2] = i, j, k
        norm2 = _norm2_of(W, members, face_weights, 3)
        if norm2 < best:
            best = norm2
            for q in range(4):
                weights[q] = 0.0
            weights[i], weights[j], weights[k] = face_weights[0], face_weights[1], face_weights[2]
    if inside:
        for q in range(4):
            weights[q] = 0.25
    return inside


@numba.njit(cache=True)
def _signed_distance(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB, d0, d1,
                     d2, max_distance, work, out):
    """Signed distance of the hulls of sets sa and sb (radii aside), B posed in A's frame by
    R_AB, p_AB; GJK starts along d (towards B) and hill-climbing at the workspace's guesses.
    Writes d, a (3), b (3) and n (3), in A's frame, into ``out`` and returns COMPUTED; or
    CULLED as soon as GJK's lower bound exceeds ``max_distance``; or FAILED."""
    W, WA, WB, weights, guesses = work[0], work[1], work[2], work[3], work[4]
    _support(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB, d0, d1, d2, W, WA,
             WB, guesses, 0)
    count = 1
    weights[0] = 1.0
    v0, v1, v2 = W[0, 0], W[0, 1], W[0, 2]
    enclosed = False
    for _ in range(_MAX_ITERATIONS):
        norm = np.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        if norm <= _TOLERANCE:
            enclosed = True  # touching or penetrating: EPA decides
            break
        _support(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB,
                 -v0 / norm, -v1 / norm, -v2 / norm, W, WA, WB,
                     guesses, count)
        lower = (v0 * W[count, 0] + v1 * W[count, 1] + v2 * W[count, 2]) / norm
        if lower > max_distance:
            return CULLED
        if norm - lower <= _TOLERANCE * (1.0 + norm):
            # Apart: v is the point of A − B nearest the origin.
            out[0] = norm
            for u in range(3):
                a, b = 0.0, 0.0
                for j in range(count):
                    a += weights[j] * WA[j, u]
                    b += weights[j] * WB[j, u]
                out[1 + u], out[4 + u] = a, b
            out[7], out[8], out[9] = -v0 / norm, -v1 / norm, -v2 / norm
            return COMPUTED
        count += 1
        if _closest_in_simplex(W, count, weights):
            enclosed = True  # the origin is inside the tetrahedron
            break
        kept = 0
        v0, v1, v2 = 0.0, 0.0, 0.0
        for j in range(count):
            if weights[j] > 0.0:
                for u in range(3):
                    W[kept, u], WA[kept, u], WB[kept, u] = W[j, u], WA[j, u], WB[j, u]
                weights[kept] = weights[j]
                v0 += weights[j] * W[j, 0]
                v1 += weights[j] * W[j, 1]
                v2 += weights[j] * W[j, 2]
                kept += 1
        count = kept
    if not enclosed or not _grow_simplex(vertices, start, adjacency_start, adjacency, sa, sb,
                                         R_AB, p_AB, work, count):
        return FAILED
    if not _expand_polytope(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB,
                            work, out):
        return FAILED
    return COMPUTED


@numba.njit(cache=True, inline="always")
def _spread(W, count):
    """How far W[count] leaves the affine hull of W[:count] (m)."""
    x0, x1, x2 = W[count, 0] - W[0, 0], W[count, 1] - W[0, 1], W[count, 2] - W[0, 2]
    if count == 1:
        return np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    e0, e1, e2 = W[1, 0] - W[0, 0], W[1, 1] - W[0, 1], W[1, 2] - W[0, 2]
    if count == 2:
        c0, c1, c2 = e1 * x2 - e2 * x1, e2 * x0 - e0 * x2, e0 * x1 - e1 * x0
        return np.sqrt((c0 * c0 + c1 * c1 + c2 * c2) / (e0 * e0 + e1 * e1 + e2 * e2))
    f0, f1, f2 = W[2, 0] - W[0, 0], W[2, 1] - W[0, 1], W[2, 2] - W[0, 2]
    c0, c1, c2 = e1 * f2 - e2 * f1, e2 * f0 - e0 * f2, e0 * f1 - e1 * f0
    return abs(c0 * x0 + c1 * x1 + c2 * x2) / np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)


@numba.njit(cache=True)
def _grow_simplex(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB, work,
                  count):
    """Adds support points until the simplex is a tetrahedron with volume; False if A − B has
    none (EPA cannot work then)."""
    W, WA, WB, guesses = work[0], work[1], work[2], work[4]
    directions = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                           [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
                           [0.577, 0.577, 0.577], [-0.577, -0.577, -0.577]])
    while count < 4:
        added = False
        for k in range(directions.shape[0] + 2):
            if k < directions.shape[0]:
                d0, d1, d2 = directions[k, 0], directions[k, 1], directions[k, 2]
            elif count == 3:
                # Across the triangle, both ways.
                e0, e1, e2 = W[1, 0] - W[0, 0], W[1, 1] - W[0, 1], W[1, 2] - W[0, 2]
                f0, f1, f2 = W[2, 0] - W[0, 0], W[2, 1] - W[0, 1], W[2, 2] - W[0, 2]
                sign = 1.0 if k == directions.shape[0] else -1.0
                d0, d1, d2 = (sign * (e1 * f2 - e2 * f1), sign * (e2 * f0 - e0 * f2),
                              sign * (e0 * f1 - e1 * f0))
            else:
                continue
            _support(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB,
                     d0, d1, d2, W, WA, WB,
                     guesses, count)
            if _spread(W, count) > 1e-9:
                count += 1
                added = True
                break
        if not added:
            return False
    return True


@numba.njit(cache=True, inline="always")
def _set_face(work, f, i, j, k):
    """Face f = (i, j, k), its unit normal (i→j × i→k) and offset; False if degenerate."""
    W, faces, normal, offset, alive = work[0], work[5], work[6], work[7], work[8]
    e0, e1, e2 = W[j, 0] - W[i, 0], W[j, 1] - W[i, 1], W[j, 2] - W[i, 2]
    f0, f1, f2 = W[k, 0] - W[i, 0], W[k, 1] - W[i, 1], W[k, 2] - W[i, 2]
    n0, n1, n2 = e1 * f2 - e2 * f1, e2 * f0 - e0 * f2, e0 * f1 - e1 * f0
    norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if norm <= 1e-18:
        return False
    faces[f, 0], faces[f, 1], faces[f, 2] = i, j, k
    normal[f, 0], normal[f, 1], normal[f, 2] = n0 / norm, n1 / norm, n2 / norm
    offset[f] = (n0 * W[i, 0] + n1 * W[i, 1] + n2 * W[i, 2]) / norm
    alive[f] = True
    return True


@numba.njit(cache=True, inline="always")
def _triangle_weights(W, i, j, k, x0, x1, x2):
    """Barycentric weights (w_i, w_j, w_k) of x's projection on the triangle's plane
    (negative outside it)."""
    e0, e1, e2 = W[j, 0] - W[i, 0], W[j, 1] - W[i, 1], W[j, 2] - W[i, 2]
    f0, f1, f2 = W[k, 0] - W[i, 0], W[k, 1] - W[i, 1], W[k, 2] - W[i, 2]
    r0, r1, r2 = x0 - W[i, 0], x1 - W[i, 1], x2 - W[i, 2]
    ee = e0 * e0 + e1 * e1 + e2 * e2
    ef = e0 * f0 + e1 * f1 + e2 * f2
    ff = f0 * f0 + f1 * f1 + f2 * f2
    re, rf = r0 * e0 + r1 * e1 + r2 * e2, r0 * f0 + r1 * f1 + r2 * f2
    det = ee * ff - ef * ef
    if det <= 0.0:
        return 1.0, -1.0, -1.0
    u = (ff * re - ef * rf) / det
    v = (ee * rf - ef * re) / det
    return 1.0 - u - v, u, v


@numba.njit(cache=True)
def _expand_polytope(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB, work,
                     out):
    """EPA from a tetrahedron that holds the origin: the face of A − B nearest it."""
    W, WA, WB, guesses = work[0], work[1], work[2], work[4]
    faces, normal, offset, alive, edges = work[5], work[6], work[7], work[8], work[9]
    c0 = (W[0, 0] + W[1, 0] + W[2, 0] + W[3, 0]) / 4.0
    c1 = (W[0, 1] + W[1, 1] + W[2, 1] + W[3, 1]) / 4.0
    c2 = (W[0, 2] + W[1, 2] + W[2, 2] + W[3, 2]) / 4.0
    nf = 0
    for i, j, k in ((0, 1, 2), (0, 3, 1), (0, 2, 3), (1, 3, 2)):
        if not _set_face(work, nf, i, j, k):
            return False
        # Outward: away from the centroid.
        if (normal[nf, 0] * (W[i, 0] - c0) + normal[nf, 1] * (W[i, 1] - c1)
                + normal[nf, 2] * (W[i, 2] - c2)) < 0.0:
            _set_face(work, nf, i, k, j)
        nf += 1
    nv = 4
    converged = False
    f = -1
    for _ in range(_MAX_ITERATIONS):
        f, best = -1, np.inf
        for g in range(nf):
            if alive[g] and offset[g] < best:
                f, best = g, offset[g]
        if f < 0 or nv == _MAX_POLYTOPE:
            return False
        _support(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB,
                 normal[f, 0], normal[f, 1], normal[f, 2], W, WA, WB,
                 guesses, nv)
        gain = normal[f, 0] * W[nv, 0] + normal[f, 1] * W[nv, 1] + normal[f, 2] * W[nv, 2] \
            - offset[f]
        if gain <= _TOLERANCE * (1.0 + abs(offset[f])):
            converged = True
            break
        new = nv
        nv += 1
        # The faces that see the new point go; their unshared edges are the horizon.
        ne = 0
        for g in range(nf):
            if not alive[g] or (normal[g, 0] * (W[new, 0] - W[faces[g, 0], 0])
                                + normal[g, 1] * (W[new, 1] - W[faces[g, 0], 1])
                                + normal[g, 2] * (W[new, 2] - W[faces[g, 0], 2])) <= 0.0:
                continue
            alive[g] = False
            for e in range(3):
                p, q = faces[g, e], faces[g, (e + 1) % 3]
                shared = -1
                for h in range(ne):
                    if edges[h, 0] == q and edges[h, 1] == p:
                        shared = h
                        break
                if shared >= 0:
                    ne -= 1
                    edges[shared, 0], edges[shared, 1] = edges[ne, 0], edges[ne, 1]
                else:
                    edges[ne, 0], edges[ne, 1] = p, q
                    ne += 1
        if nf + ne > _MAX_FACES:
            kept = 0
            for g in range(nf):
                if alive[g]:
                    faces[kept, 0], faces[kept, 1], faces[kept, 2] = \
                        faces[g, 0], faces[g, 1], faces[g, 2]
                    for u in range(3):
                        normal[kept, u] = normal[g, u]
                    offset[kept] = offset[g]
                    alive[kept] = True
                    kept += 1
            nf = kept
            if nf + ne > _MAX_FACES:
                return False
        for h in range(ne):
            if not _set_face(work, nf, edges[h, 0], edges[h, 1], new):
                return False
            nf += 1
    if not converged:
        return False
    # The origin's projection on face f. A face of A − B is often split into coplanar
    # triangles: take the one that holds the projection.
    x0, x1, x2 = offset[f] * normal[f, 0], offset[f] * normal[f, 1], offset[f] * normal[f, 2]
    chosen = f
    for g in range(nf):
        if alive[g] and offset[g] - offset[f] <= _TOLERANCE * (1.0 + abs(offset[f])) and (
                normal[g, 0] * normal[f, 0] + normal[g, 1] * normal[f, 1]
                + normal[g, 2] * normal[f, 2]) > 1.0 - 1e-9:
            w0, w1, w2 = _triangle_weights(W, faces[g, 0], faces[g, 1], faces[g, 2], x0, x1, x2)
            if min(w0, w1, w2) >= -1e-9:
                chosen = g
                break
    i, j, k = faces[chosen, 0], faces[chosen, 1], faces[chosen, 2]
    w0, w1, w2 = _triangle_weights(W, i, j, k, x0, x1, x2)
    w0, w1, w2 = max(w0, 0.0), max(w1, 0.0), max(w2, 0.0)
    total = w0 + w1 + w2
    w0, w1, w2 = w0 / total, w1 / total, w2 / total
    out[0] = -offset[f]
    for u in range(3):
        out[1 + u] = w0 * WA[i, u] + w1 * WA[j, u] + w2 * WA[k, u]
        out[4 + u] = w0 * WB[i, u] + w1 * WB[j, u] + w2 * WB[k, u]
        out[7 + u] = normal[f, u]
    return True
