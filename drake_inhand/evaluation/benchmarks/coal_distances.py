"""The estimator's link–object distance queries answered by coal, against ``convex_distance``.

``step_phases --coal`` records the compiled distance queries (``ShapeTable.nearest``) of the
counted steps, then answers the same queries again with ours and with coal (GJK/EPA, the
``coal`` package on PyPI), and compares the distances and the time a step.

coal answers from the same Drake shapes the estimator's model holds: a ``Box``, ``Sphere``
or ``Capsule`` as coal's own primitive, a ``Convex`` or ``Mesh`` as the convex hull that
Drake computes for it (its polygons cut into triangle fans). It is asked what the compiled
query answers: per group of pairs (a link), the nearest pair within ``max_distance``. Both
skip the pairs whose bounding spheres are farther apart than ``max_distance``; ours also
stops a pair's GJK as soon as it cannot come nearer than the group's nearest so far, which
coal's distance query cannot. coal's GJK and EPA run to our tolerance (:data:`TOLERANCE`).

coal is a development dependency (``pip install -e .[dev]``); without it this module still
imports (``coal`` is then None), and :func:`compare` says what is missing.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import time

import numpy as np
from pydrake.geometry import Box, Capsule, Convex, Mesh, Sphere

from drake_inhand.model.convex_distance import ShapeTable

try:
    import coal
except ImportError:  # a development dependency: only --coal needs it
    coal = None

# GJK and EPA tolerance (m) asked of coal: that of convex_distance's kernels.
TOLERANCE = 1e-10
# Largest |d_ours − d_coal| (m) for two answers to agree.
AGREEMENT = 1e-9


@dc.dataclass(frozen=True)
class Query:
    """One call of ``ShapeTable.nearest``: its arguments and our answer (see that method).

    distance : (groups,) our nearest distance per group, inf where none within max_distance.
    failed : (pairs,) the pairs ours could not answer (the model asks Drake for them).
    """

    table: ShapeTable
    pairs: np.ndarray
    asked: np.ndarray
    R_PB: np.ndarray
    p_PB: np.ndarray
    max_distance: float
    distance: np.ndarray
    failed: np.ndarray


class QueryRecorder:
    """Records every ``ShapeTable.nearest`` call made while ``counting`` is set, inside
    :meth:`installed`. Recording copies the arguments; it changes no answer."""

    def __init__(self):
        self.queries: list[Query] = []
        self.counting = False

    @contextlib.contextmanager
    def installed(self):
        """Wraps ``ShapeTable.nearest`` (the class's: the model's table is its own detail)
        for the duration of the block."""
        original = ShapeTable.nearest
        recorder = self

        def recording(table, pairs, asked, R_PB, p_PB, max_distance):
            answer = original(table, pairs, asked, R_PB, p_PB, max_distance)
            if recorder.counting:
                recorder.queries.append(Query(
                    table, pairs, asked.copy(), R_PB.copy(), p_PB.copy(), float(max_distance),
                    answer[0].copy(), answer[4].copy()))
            return answer

        ShapeTable.nearest = recording
        try:
            yield self
        finally:
            ShapeTable.nearest = original


def coal_shape(shape):
    """coal's geometry of a Drake shape, in the shape's own frame G."""
    if isinstance(shape, Box):
        return coal.Box(shape.width(), shape.depth(), shape.height())
    if isinstance(shape, Sphere):
        return coal.Sphere(shape.radius())
    if isinstance(shape, Capsule):
        return coal.Capsule(shape.radius(), shape.length())
    if isinstance(shape, Convex | Mesh):
        hull = shape.GetConvexHull()
        points = coal.StdVec_Vec3s()
        for i in range(hull.num_vertices()):
            points.append(np.array(hull.vertex(i)))
        triangles = coal.StdVec_Triangle()
        data, k = hull.face_data(), 0
        while k < len(data):
            face = data[k + 1: k + 1 + data[k]]
            for j in range(1, len(face) - 1):
                triangles.append(coal.Triangle(face[0], face[j], face[j + 1]))
            k += data[k] + 1
        return coal.Convex(points, triangles)
    raise ValueError(f"coal_distances: no coal shape for a Drake {type(shape).__name__}")


class CoalTable:
    """The sets of one ShapeTable as coal shapes, with a ``ComputeDistance`` per pair."""

    def __init__(self, table: ShapeTable, pairs: np.ndarray):
        if any(s.shape is None for s in table.sets):
            raise ValueError("coal_distances: the shape table's sets do not name their Drake "
                             "shapes (made without convex_set)")
        self.table = table
        self.pairs = pairs
        # Kept: a ComputeDistance holds only pointers to its two shapes.
        self.shapes = [coal_shape(s.shape) for s in table.sets]
        self.R_BG = np.array([s.X_BG.rotation().matrix() for s in table.sets])
        self.p_BG = np.array([s.X_BG.translation() for s in table.sets])
        self.set_body = np.zeros(len(table.sets), dtype=np.int64)
        self.set_body[pairs[:, 0]] = pairs[:, 2]
        self.set_body[pairs[:, 1]] = pairs[:, 3]
        self.bound_sum = table.bound[pairs[:, 0]] + table.bound[pairs[:, 1]]
        self.compute = [coal.ComputeDistance(self.shapes[a], self.shapes[b])
                        for a, b in pairs[:, :2]]
        self.poses = [coal.Transform3s() for _ in table.sets]
        self.request = coal.DistanceRequest()
        self.request.enable_signed_distance = True
        self.request.gjk_convergence_criterion_type = coal.GJKConvergenceCriterionType.Absolute
        self.request.gjk_tolerance = TOLERANCE
        self.request.epa_tolerance = TOLERANCE
        self.result = coal.DistanceResult()
        # Pairs handed to coal (past the bounding spheres), over all calls.
        self.pairs_computed = 0

    def candidates(self, asked: np.ndarray, R_PB: np.ndarray, p_PB: np.ndarray,
                   max_distance: float) -> np.ndarray:
        """The pairs of the asked groups whose bounding spheres are within ``max_distance``;
        sets the poses in P of their shapes."""
        R_PS, p_PS = R_PB[self.set_body], p_PB[self.set_body]
        centre_P = np.einsum("sij,sj->si", R_PS, self.table.centre) + p_PS
        between = centre_P[self.pairs[:, 1]] - centre_P[self.pairs[:, 0]]
        gap = np.sqrt(np.einsum("ij,ij->i", between, between)) - self.bound_sum
        candidates = np.flatnonzero(asked[self.pairs[:, 4]] & (gap <= max_distance))
        R_PG = R_PS @ self.R_BG
        p_PG = np.einsum("sij,sj->si", R_PS, self.p_BG) + p_PS
        for s in set(self.pairs[candidates, :2].ravel().tolist()):
            self.poses[s].setTransform(R_PG[s], p_PG[s])
        return candidates

    def nearest(self, asked: np.ndarray, R_PB: np.ndarray, p_PB: np.ndarray,
                max_distance: float) -> np.ndarray:
        """Per group, the signed distance of its nearest pair within ``max_distance`` (inf
        where none), as ``ShapeTable.nearest`` answers it (same arguments)."""
        pairs = self.pairs
        candidates = self.candidates(asked, R_PB, p_PB, max_distance)
        distance = np.full(asked.shape[0], np.inf)
        poses, request, result = self.poses, self.request, self.result
        self.pairs_computed += len(candidates)
        for i in candidates.tolist():
            a, b, _, _, group = pairs[i].tolist()
            result.clear()  # a result keeps the least distance of the calls it has seen
            d = self.compute[i](poses[a], poses[b], request, result)
            if d <= max_distance and d < distance[group]:
                distance[group] = d
        return distance


def _best_time(answer, queries, repeats: int) -> float:
    """The least total wall time (s) of ``repeats`` passes of ``answer`` over ``queries``."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for query in queries:
            answer(query)
        best = min(best, time.perf_counter() - start)
    return best


def compare(queries: list[Query], steps: int, repeats: int = 3) -> dict:
    """Answers the recorded ``queries`` of ``steps`` filter steps with ours and with coal.

    Returns the time a step of each (µs, the least of ``repeats`` passes), and of coal's
    calls alone; the pairs asked and those coal computes a step; and the agreement: per
    asked group, our distance against coal's. A
    group that holds a pair ours failed on is left out (the model asks Drake for it). Two
    answers agree when both are inf, or both finite within :data:`AGREEMENT`, or one is inf
    and the other within :data:`AGREEMENT` of ``max_distance``.

    Raises
    ------
    RuntimeError
        If coal is not installed.
    """
    if coal is None:
        raise RuntimeError("--coal needs the coal package: pip install coal (or the [dev] extra)")
    if not queries:
        raise ValueError("coal_distances: no distance query was recorded")
    coal_tables = {}
    for query in queries:
        if id(query.table) not in coal_tables:
            coal_tables[id(query.table)] = CoalTable(query.table, query.pairs)

    def ours(query):
        return query.table.nearest(query.pairs, query.asked, query.R_PB, query.p_PB,
                                   query.max_distance)

    def theirs(query):
        return coal_tables[id(query.table)].nearest(query.asked, query.R_PB, query.p_PB,
                                                   query.max_distance)

    compared, largest, disagreements, skipped = 0, 0.0, [], 0
    for k, query in enumerate(queries):
        coal_distance = theirs(query)
        failed_groups = set(query.pairs[query.failed, 4].tolist())
        for group in np.flatnonzero(query.asked).tolist():
            if group in failed_groups:
                skipped += 1
                continue
            compared += 1
            d_ours, d_coal = float(query.distance[group]), float(coal_distance[group])
            if np.isinf(d_ours) and np.isinf(d_coal):
                continue
            if np.isinf(d_ours) or np.isinf(d_coal):
                finite = d_coal if np.isinf(d_ours) else d_ours
                if query.max_distance - finite > AGREEMENT:
                    disagreements.append((k, group, d_ours, d_coal))
                continue
            largest = max(largest, abs(d_ours - d_coal))
            if abs(d_ours - d_coal) > AGREEMENT:
                disagreements.append((k, group, d_ours, d_coal))
    pairs_computed = sum(table.pairs_computed for table in coal_tables.values())
    ours_time = _best_time(ours, queries, repeats)
    coal_time = _best_time(theirs, queries, repeats)
    # coal's calls alone: each query's pairs and poses prepared beforehand (a bound on what
    # the estimator would pay calling coal from Python).
    prepared = []
    for query in queries:
        table = coal_tables[id(query.table)]
        candidates = table.candidates(query.asked, query.R_PB, query.p_PB, query.max_distance)
        prepared.append([(table.compute[i], coal.Transform3s(table.poses[a]),
                          coal.Transform3s(table.poses[b]), table.request, table.result)
                         for i, (a, b) in zip(candidates.tolist(),
                                              query.pairs[candidates, :2].tolist(),
                                              strict=True)])

    def calls_only(calls):
        for compute, pose_a, pose_b, request, result in calls:
            result.clear()
            compute(pose_a, pose_b, request, result)

    calls_time = _best_time(calls_only, prepared, repeats)
    pairs_asked = sum(int(query.asked[query.pairs[:, 4]].sum()) for query in queries)
    return {
        "coal_version": ".".join(str(getattr(coal, f"COAL_{part}_VERSION"))
                                 for part in ("MAJOR", "MINOR", "PATCH")),
        "steps": steps,
        "queries": len(queries),
        "pairs_asked_per_step": pairs_asked / steps,
        "coal_pairs_computed_per_step": pairs_computed / steps,
        "ours_us_per_step": 1e6 * ours_time / steps,
        "coal_us_per_step": 1e6 * coal_time / steps,
        "coal_calls_only_us_per_step": 1e6 * calls_time / steps,
        "tolerance_m": TOLERANCE,
        "agreement_m": AGREEMENT,
        "groups_compared": compared,
        "groups_skipped_failed": skipped,
        "max_abs_difference_m": largest,
        "disagreements": [{"query": k, "group": g, "ours": a, "coal": b}
                          for k, g, a, b in disagreements[:10]],
        "num_disagreements": len(disagreements),
    }
