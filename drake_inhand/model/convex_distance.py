"""Signed distance between convex shapes, compiled: the shapes and the batched query.

Why our own: the flat links' gaps and contact detection ask for the distance between links
and the object every step; through pydrake every pair is a call of its own (and EPA when
they penetrate), here one compiled call answers every pair of a query
(``docs/performance.md`` has the timings).

A shape is the convex hull of its vertices inflated by a radius: a box is its 8 corners, a
sphere its centre, a capsule its segment, a mesh (``Convex``, or ``Mesh``, which Drake's pair
queries also take as its hull) its convex hull. A cylinder and an ellipsoid have no such exact
form: they are polytopes a bounded distance off the surface (:func:`convex_set` states the
bounds, ``CYLINDER_ERROR`` and ``ELLIPSOID_ERROR``), with their vertices pushed out so that
the polytope lies as much outside the shape as inside. A support point of a hull of many
vertices is found by hill-climbing along its edges, which on a convex polytope ends at the
maximum. Other shapes (half spaces, say) are not supported (``convex_set`` returns None). A
pair whose cores penetrate without volume (two coincident sphere centres, say) reports
failure, and the caller asks Drake.

A pair (A, B): the signed distance d (m, negative when penetrating), witness points a on A
and b on B, and the unit normal n outward from A towards B, with b − a = d n.

This module builds the shapes (:func:`convex_set`), packs them for the compiled query
(:class:`ShapeTable`) and runs the query over pairs; :mod:`drake_inhand.model.gjk_epa` holds
the support functions and GJK/EPA of one pair.
"""

from __future__ import annotations

import dataclasses as dc
import functools

import numba
import numpy as np
from pydrake.geometry import Box, Capsule, Convex, Cylinder, Ellipsoid, Mesh, Sphere
from pydrake.math import RigidTransform
from scipy.spatial import ConvexHull

from drake_inhand.model.gjk_epa import COMPUTED, FAILED, signed_distance, workspace

# Hulls of at most this many vertices are scanned; larger ones are hill-climbed.
_SCAN_LIMIT = 32

# The 26 directions of a cube's faces, edges and corners.
_SEED_DIRECTIONS = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)
                             if (x, y, z) != (0, 0, 0)], dtype=float)
_SEED_DIRECTIONS /= np.linalg.norm(_SEED_DIRECTIONS, axis=1)[:, None]

# A cylinder's rings are regular polygons of this many vertices: the polygon with vertex
# radius 2r/(1 + cos(π/N)) lies between the circles r ± r tan²(π/2N), so its error is
# CYLINDER_ERROR · r, 1.93e-5 m at r = 5 cm (under the 0.02 mm asked of objects a hand holds).
CYLINDER_SIDES = 80
CYLINDER_ERROR = float(np.tan(np.pi / (2 * CYLINDER_SIDES)) ** 2)

# An ellipsoid is a Fibonacci sphere of this many points scaled by its semi-axes; its error
# (ELLIPSOID_ERROR · the largest semi-axis, below) is 4.7e-5 m at 5 cm, under the 0.05 mm
# asked of objects a hand holds. More points cost hill-climbing steps on every query.
ELLIPSOID_POINTS = 2000


@functools.cache
def _unit_sphere_polytope() -> tuple[np.ndarray, tuple[tuple[int, ...], ...], float]:
    """A Fibonacci sphere of ELLIPSOID_POINTS points, pushed out so that its hull lies
    between the spheres 1 ± e: the points (V, 3), their hull's edges as neighbours, and e.

    The hull of points on the unit sphere lies between the spheres ρ and 1, ρ the least
    distance of its faces' planes from the centre; scaled by 2/(1 + ρ) it lies between
    1 ± (1 − ρ)/(1 + ρ)."""
    i = np.arange(ELLIPSOID_POINTS) + 0.5
    z = 1.0 - 2.0 * i / ELLIPSOID_POINTS
    azimuth = np.pi * (1.0 + np.sqrt(5.0)) * i
    ring = np.sqrt(1.0 - z * z)
    points = np.column_stack([ring * np.cos(azimuth), ring * np.sin(azimuth), z])
    hull = ConvexHull(points)
    rho = float((-hull.equations[:, 3]).min())
    neighbours = [set() for _ in points]
    for a, b, c in hull.simplices:
        neighbours[a].update((b, c))
        neighbours[b].update((a, c))
        neighbours[c].update((a, b))
    return (points * (2.0 / (1.0 + rho)), tuple(tuple(sorted(int(j) for j in n))
                                               for n in neighbours), (1.0 - rho) / (1.0 + rho))


ELLIPSOID_ERROR = _unit_sphere_polytope()[2]


@dc.dataclass(frozen=True)
class ConvexSet:
    """A convex shape: the hull of ``vertices`` (V, 3), in its body's frame, inflated by
    ``radius`` (m). ``neighbours[i]`` are the vertices joined to vertex i by a hull edge
    (empty for sets small enough to scan). ``shape`` and ``X_BG`` are the Drake shape and
    its pose in the body it was made from (None if not made by :func:`convex_set`), for
    building the same shape elsewhere (another distance library)."""

    vertices: np.ndarray
    radius: float
    neighbours: tuple[tuple[int, ...], ...]
    shape: object = dc.field(default=None, compare=False)
    X_BG: RigidTransform | None = dc.field(default=None, compare=False)


def convex_set(shape, X_BG: RigidTransform) -> ConvexSet | None:
    """The ConvexSet of a Drake shape posed at X_BG in its body B, or None if unsupported.

    Boxes, spheres, capsules and meshes' hulls are exact. A cylinder (radius r, length L,
    axis z of its frame) is a prism of two regular CYLINDER_SIDES-gons at ±L/2, an ellipsoid
    (semi-axes a, b, c) a scaled, pushed-out Fibonacci sphere (``_unit_sphere_polytope``);
    each lies between the shape shrunk and grown by its error — CYLINDER_ERROR · r
    (≤ 1.93e-5 m for r ≤ 5 cm), ELLIPSOID_ERROR · max(a, b, c) (≤ 4.7e-5 m for semi-axes
    ≤ 5 cm) — so their support functions, and every signed distance to them (apart or
    penetrating), are within that error of the exact shape's."""
    R, p = X_BG.rotation().matrix(), X_BG.translation()

    def made(vertices, radius, neighbours=()):
        return ConvexSet(vertices, radius, neighbours, shape=shape, X_BG=X_BG)

    if isinstance(shape, Box):
        half = np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        return made(corners * half @ R.T + p, 0.0)
    if isinstance(shape, Sphere):
        return made(p[None, :].copy(), shape.radius())
    if isinstance(shape, Capsule):
        ends = np.array([[0.0, 0.0, -shape.length() / 2.0], [0.0, 0.0, shape.length() / 2.0]])
        return made(ends @ R.T + p, shape.radius())
    if isinstance(shape, Cylinder):
        n, r = CYLINDER_SIDES, shape.radius()
        angle = 2.0 * np.pi * np.arange(n) / n
        rim = 2.0 * r / (1.0 + np.cos(np.pi / n))
        ring = np.column_stack([rim * np.cos(angle), rim * np.sin(angle), np.zeros(n)])
        half = shape.length() / 2.0
        vertices = np.concatenate([ring - [0.0, 0.0, half], ring + [0.0, 0.0, half]])
        # Vertex k of the lower ring and n + k above it: each joined to its two ring
        # neighbours and to its partner in the other ring, the prism's edges.
        neighbours = tuple(tuple(sorted((base + (k + 1) % n, base + (k - 1) % n,
                                         n - base + k)))
                           for base in (0, n) for k in range(n))
        return made(vertices @ R.T + p, 0.0, neighbours)
    if isinstance(shape, Ellipsoid):
        unit, neighbours, _ = _unit_sphere_polytope()
        vertices = unit * [shape.a(), shape.b(), shape.c()]
        return made(vertices @ R.T + p, 0.0, neighbours)
    if isinstance(shape, Convex | Mesh):
        hull = shape.GetConvexHull()
        vertices = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
        if len(vertices) <= _SCAN_LIMIT:
            return made(vertices @ R.T + p, 0.0)
        neighbours = [set() for _ in vertices]
        data, k = hull.face_data(), 0
        while k < len(data):
            face = data[k + 1: k + 1 + data[k]]
            for i, j in zip(face, face[1:] + face[:1], strict=True):
                neighbours[i].add(j)
                neighbours[j].add(i)
            k += data[k] + 1
        return made(vertices @ R.T + p, 0.0, tuple(tuple(sorted(n)) for n in neighbours))
    return None


class ShapeTable:
    """ConvexSets packed for the compiled query: set s (``sets[s]``) owns the vertices
    ``start[s]:start[s + 1]``; vertex i's neighbours are
    ``adjacency[adjacency_start[i]:adjacency_start[i + 1]]`` (indices into all vertices)."""

    def __init__(self, sets: list[ConvexSet]):
        self.sets = tuple(sets)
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
    work = workspace()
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
        status = signed_distance(vertices, start, adjacency_start, adjacency, sa, sb, R_AB,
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


@numba.njit(cache=True, inline="always")
def _seed(seeds, seed_directions, s, d0, d1, d2):
    """The seed vertex of set s whose direction is nearest d."""
    best, best_value = 0, -np.inf
    for k in range(seed_directions.shape[0]):
        value = seed_directions[k, 0] * d0 + seed_directions[k, 1] * d1 + seed_directions[k, 2] * d2
        if value > best_value:
            best, best_value = k, value
    return seeds[s, best]
