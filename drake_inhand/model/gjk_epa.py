"""GJK and EPA of one pair of convex sets, compiled: the kernels of ``convex_distance``.

The sets are the packed hulls of :class:`drake_inhand.model.convex_distance.ShapeTable`
(vertices, per-set start indices, edge adjacency for hill-climbing). GJK finds the distance
of two apart hulls from a simplex of support points of A − B; when the origin is enclosed,
EPA expands the simplex into a polytope until its face nearest the origin is a face of
A − B, which gives the penetration depth. All computation is in A's frame.
"""

from __future__ import annotations

import numba
import numpy as np

# Convergence of GJK and EPA: upper minus lower bound of the distance (m), relative to 1 + |d|.
_TOLERANCE = 1e-10
_MAX_ITERATIONS = 128
_MAX_POLYTOPE = 128  # EPA's vertices
_MAX_FACES = 2 * _MAX_POLYTOPE

COMPUTED, CULLED, FAILED = 0, 1, 2  # status of a pair


@numba.njit(cache=True)
def workspace():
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
def support_index(vertices, lo, hi, adjacency_start, adjacency, d0, d1, d2, guess):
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
    ia = support_index(vertices, start[sa], start[sa + 1], adjacency_start, adjacency,
                        d0, d1, d2, guesses[0])
    # B's support along −d, d taken into B's frame.
    e0 = -(R_AB[0, 0] * d0 + R_AB[1, 0] * d1 + R_AB[2, 0] * d2)
    e1 = -(R_AB[0, 1] * d0 + R_AB[1, 1] * d1 + R_AB[2, 1] * d2)
    e2 = -(R_AB[0, 2] * d0 + R_AB[1, 2] * d1 + R_AB[2, 2] * d2)
    ib = support_index(vertices, start[sb], start[sb + 1], adjacency_start, adjacency,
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
def signed_distance(vertices, start, adjacency_start, adjacency, sa, sb, R_AB, p_AB, d0, d1,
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
