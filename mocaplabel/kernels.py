"""Compiled kernels: the geometric functions of Table 4.1 for one point set, and the tree search.

They live in one module on purpose: numba's on-disk cache keys each function on its own source file, so
a kernel inlined from another module would keep running a stale copy after that module changed.

Tree search (thesis §4.4.2): markers are assigned in a fixed order; each weak classifier is checked at
the level where its last marker gets assigned, and the first one that fails prunes the whole branch.
Candidates may outnumber markers (ghosts, other body markers): any candidate may go to any marker, each
at most once.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _norm3(x: float, y: float, z: float) -> float:
    return (x * x + y * y + z * z) ** 0.5


COSINE_KIND_OFFSET = 10  # kind 11, 16, 17: the cosine of g1, g6, g7 (search plans avoid arccos)


def cosine_plan(
    kinds: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rewrite angle classifiers (g1, g6, g7) as intervals on the cosine: arccos is monotonic, so
    lo < angle < hi  <=>  cos(hi) < cos(angle) < cos(lo), and the hot loop skips an arccos per check."""
    kinds = kinds.copy()
    lo2, hi2 = lo.copy(), hi.copy()
    ang = np.isin(kinds, (1, 6, 7))
    kinds[ang] += COSINE_KIND_OFFSET
    a_lo, a_hi = lo[ang], hi[ang]
    lo2[ang] = np.where(a_hi >= np.pi, -2.0, np.cos(np.clip(a_hi, 0.0, np.pi)))
    hi2[ang] = np.where(a_lo < 0.0, 2.0, np.cos(np.clip(a_lo, 0.0, np.pi)))
    empty = (a_lo >= np.pi) | (a_hi <= 0.0)  # no angle in [0, pi] lies inside: reject everything
    lo2[np.flatnonzero(ang)[empty]] = 2.0
    hi2[np.flatnonzero(ang)[empty]] = -2.0
    return kinds, lo2, hi2


@njit(cache=True)
def feature_value(kind: int, cloud: np.ndarray, ia: int, ib: int, ic: int, id_: int) -> float:
    """g_kind on candidates ia..id_ of one canonical cloud (m, 3); the solver's inner loop.
    Kinds 11, 16, 17 return the cosine of g1, g6, g7 (see :func:`cosine_plan`)."""
    ax = cloud[ia, 0]
    ay = cloud[ia, 1]
    az = cloud[ia, 2]
    ux = cloud[ib, 0] - ax
    uy = cloud[ib, 1] - ay
    uz = cloud[ib, 2] - az
    if kind == 2:
        return _norm3(ux, uy, uz)
    if kind == 4:
        return -uz
    if kind == 7 or kind == 17:
        n = _norm3(ux, uy, uz)
        c = uz / n if n > 0 else np.nan
        if c != c:  # zero-length segment: undefined, rejected like numpy's NaN
            return c
        c = min(1.0, max(-1.0, c))
        return c if kind == 17 else np.arccos(c)
    if kind == 1 or kind == 11 or kind == 5 or kind == 8 or kind == 9:
        vx = cloud[ic, 0] - ax
        vy = cloud[ic, 1] - ay
        vz = cloud[ic, 2] - az
        if kind == 5:
            nv = _norm3(vx, vy, vz)
            return _norm3(ux, uy, uz) / nv if nv > 0 else np.nan
        if kind == 1 or kind == 11:
            n = _norm3(ux, uy, uz) * _norm3(vx, vy, vz)
            c = (ux * vx + uy * vy + uz * vz) / n if n > 0 else np.nan
            if c != c:  # zero-length segment: undefined, rejected like numpy's NaN
                return c
            c = min(1.0, max(-1.0, c))
            return c if kind == 11 else np.arccos(c)
        cz = ux * vy - uy * vx
        if kind == 9:
            return cz
        cx = uy * vz - uz * vy
        cy = uz * vx - ux * vz
        return 0.5 * _norm3(cx, cy, cz)
    # kinds 3 and 6 use segment CD
    wx = cloud[id_, 0] - cloud[ic, 0]
    wy = cloud[id_, 1] - cloud[ic, 1]
    wz = cloud[id_, 2] - cloud[ic, 2]
    nu = _norm3(ux, uy, uz)
    nw = _norm3(wx, wy, wz)
    if kind == 3:
        s = nu + nw
        return 2.0 * (nu - nw) / s if s > 0 else np.nan
    n = nu * nw
    c = (ux * wx + uy * wy + uz * wz) / n if n > 0 else np.nan
    if c != c:  # zero-length segment: undefined, rejected like numpy's NaN
        return c
    c = min(1.0, max(-1.0, c))
    return c if kind == 16 else np.arccos(c)


# status bits of a search
TRUNCATED_SOLUTIONS = 1
TRUNCATED_NODES = 2


@njit(cache=True)
def search(
    cloud: np.ndarray,
    order: np.ndarray,
    lvl_ptr: np.ndarray,
    kinds: np.ndarray,
    idx: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    n_model: int,
    max_solutions: int,
    max_nodes: int,
    solutions: np.ndarray,
) -> tuple[int, int, int]:
    """Fill ``solutions`` (max_solutions, len(order)) with candidate indices per solver marker (in
    ``order``'s order) and return (n_solutions, node evaluations, status bits).

    Classifiers j in lvl_ptr[L]:lvl_ptr[L+1] are those completed at level L; ``idx`` holds model-marker
    indices, read through ``assign`` which is indexed by model marker.
    """
    n = order.shape[0]
    m = cloud.shape[0]
    assign = np.full(n_model, -1, dtype=np.int64)
    used = np.zeros(m, dtype=np.bool_)
    ptr = np.zeros(n + 1, dtype=np.int64)
    nodes = 0
    nsol = 0
    status = 0
    if n == 0 or m < n:
        return 0, 0, 0
    level = 0
    while level >= 0:
        mk = order[level]
        if assign[mk] >= 0:
            used[assign[mk]] = False
            assign[mk] = -1
        c = ptr[level]
        advanced = False
        while c < m:
            if not used[c]:
                assign[mk] = c
                nodes += 1
                ok = True
                for j in range(lvl_ptr[level], lvl_ptr[level + 1]):
                    v = feature_value(
                        kinds[j], cloud, assign[idx[j, 0]], assign[idx[j, 1]], assign[idx[j, 2]],
                        assign[idx[j, 3]],
                    )
                    if not (v > lo[j] and v < hi[j]):
                        ok = False
                        break
                if ok:
                    ptr[level] = c + 1
                    used[c] = True
                    advanced = True
                    break
                assign[mk] = -1
            c += 1
        if not advanced:
            ptr[level] = 0
            level -= 1
            continue
        if level == n - 1:
            for k in range(n):
                solutions[nsol, k] = assign[order[k]]
            nsol += 1
            if nsol >= max_solutions:
                status |= TRUNCATED_SOLUTIONS
                break
            continue
        if nodes >= max_nodes:
            status |= TRUNCATED_NODES
            break
        level += 1
        ptr[level] = 0
    return nsol, nodes, status


@njit(cache=True)
def search_many(
    points: np.ndarray,
    offsets: np.ndarray,
    order: np.ndarray,
    lvl_ptr: np.ndarray,
    kinds: np.ndarray,
    idx: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    n_model: int,
    max_solutions: int,
    max_nodes: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Search every frame of a batch: frame f is points[offsets[f]:offsets[f+1]] (canonical, mm).

    Returns (solutions (F, max_solutions, n), n_solutions (F,), nodes (F,), status (F,)).
    """
    n_frames = offsets.shape[0] - 1
    n = order.shape[0]
    sols = np.full((n_frames, max_solutions, n), -1, dtype=np.int64)
    nsol = np.zeros(n_frames, dtype=np.int64)
    nodes = np.zeros(n_frames, dtype=np.int64)
    status = np.zeros(n_frames, dtype=np.int64)
    for f in range(n_frames):
        cloud = points[offsets[f] : offsets[f + 1]]
        a, b, c = search(cloud, order, lvl_ptr, kinds, idx, lo, hi, n_model, max_solutions, max_nodes,
                         sols[f])
        nsol[f] = a
        nodes[f] = b
        status[f] = c
    return sols, nsol, nodes, status


@njit(cache=True)
def strong_accepts(
    labelled: np.ndarray, kinds: np.ndarray, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> np.ndarray:
    """(K,) bool: does every weak classifier accept labelled frame k of (K, n_model, 3)? Stops at the
    first rejection, which makes scoring millions of wrong labellings cheap."""
    out = np.ones(labelled.shape[0], dtype=np.bool_)
    for k in range(labelled.shape[0]):
        cloud = labelled[k]
        for j in range(kinds.shape[0]):
            v = feature_value(kinds[j], cloud, idx[j, 0], idx[j, 1], idx[j, 2], idx[j, 3])
            if not (v > lo[j] and v < hi[j]):
                out[k] = False
                break
    return out
