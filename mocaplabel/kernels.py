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



# ---------------------------------------------------------------- occlusion-tolerant search
_ONE = np.uint64(1)
_ALL = np.uint64(0xFFFFFFFFFFFFFFFF)


@njit(cache=True, inline="always")
def _bit(c: int) -> np.uint64:
    return _ONE << np.uint64(c & 63)


@njit(cache=True)
def pair_compat(cloud: np.ndarray, kinds: np.ndarray, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                n_model: int) -> np.ndarray:
    """compat[a, b, ca] (bitset words): candidates marker b may take while marker a holds ca, under every
    two-marker weak classifier (g2, g4, g7) over {a, b}. Lets the occlusion search see, right after an
    assignment, which later markers can no longer be given any candidate (forward checking)."""
    m = cloud.shape[0]
    words = max(1, (m + 63) // 64)
    compat = np.empty((n_model, n_model, m, words), dtype=np.uint64)
    for w in range(words):
        k = min(64, m - 64 * w)
        word = _ALL if k == 64 else (_ONE << np.uint64(k)) - _ONE
        compat[:, :, :, w] = word
    for j in range(kinds.shape[0]):
        kd = kinds[j]
        if kd != 2 and kd != 4 and kd != 7 and kd != 17:
            continue
        a = idx[j, 0]
        b = idx[j, 1]
        if a == b:
            continue
        for ca in range(m):
            for cb in range(m):
                if ca == cb:
                    continue
                v = feature_value(kd, cloud, ca, cb, ca, ca)
                if not (v > lo[j] and v < hi[j]):
                    compat[a, b, ca, cb >> 6] &= ~_bit(cb)
                    compat[b, a, cb, ca >> 6] &= ~_bit(ca)
    return compat


@njit(cache=True, inline="always")
def _popcount(x: np.uint64) -> int:
    x = x - ((x >> np.uint64(1)) & np.uint64(0x5555555555555555))
    x = (x & np.uint64(0x3333333333333333)) + ((x >> np.uint64(2)) & np.uint64(0x3333333333333333))
    x = (x + (x >> np.uint64(4))) & np.uint64(0x0F0F0F0F0F0F0F0F)
    return int((x * np.uint64(0x0101010101010101)) >> np.uint64(56))


@njit(cache=True)
def _forward(dom: np.ndarray, level: int, order: np.ndarray, mk: int, c: int, compat: np.ndarray,
             used: np.ndarray) -> int:
    """Fill dom[level + 1] for the markers after ``level`` (narrowed by mk = c; c < 0: mk hidden) and
    return how many more markers can still be assigned at most: min(markers with a free candidate left,
    free candidates that some later marker may still take). A ghost no marker can take stops counting."""
    n = order.shape[0]
    words = used.shape[0]
    feasible = 0
    reach = 0
    for w in range(words):
        union = np.uint64(0)
        for k in range(level + 1, n):
            y = order[k]
            d = dom[level, y, w]
            if c >= 0:
                d &= compat[mk, y, c, w]
            dom[level + 1, y, w] = d
            union |= d & ~used[w]
        reach += _popcount(union)
    for k in range(level + 1, n):
        y = order[k]
        for w in range(words):
            if dom[level + 1, y, w] & ~used[w]:
                feasible += 1
                break
    return min(feasible, reach)


@njit(cache=True)
def _leaf_support(assign: np.ndarray, order: np.ndarray, idx: np.ndarray, out: np.ndarray) -> None:
    """out[k] = weak classifiers evaluated (every marker assigned) that read marker order[k]."""
    n = order.shape[0]
    pos = np.full(assign.shape[0], -1, dtype=np.int64)
    for k in range(n):
        pos[order[k]] = k
        out[k] = 0
    for j in range(idx.shape[0]):
        if assign[idx[j, 0]] < 0 or assign[idx[j, 1]] < 0 or assign[idx[j, 2]] < 0 or assign[idx[j, 3]] < 0:
            continue
        for s in range(4):
            x = idx[j, s]
            seen = False
            for t in range(s):
                if idx[j, t] == x:
                    seen = True
            if not seen:
                out[pos[x]] += 1


@njit(cache=True)
def _search_hidden(cloud: np.ndarray, order: np.ndarray, lvl_ptr: np.ndarray, kinds: np.ndarray,
                   idx: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_model: int, n_hidden: int,
                   max_solutions: int, max_nodes: int, compat: np.ndarray, solutions: np.ndarray,
                   support: np.ndarray, nodes: int) -> tuple[int, int, int]:
    """Every labelling with at most ``n_hidden`` hidden markers (see :func:`search_occluded`); returns
    (n_solutions, nodes so far, status bits)."""
    n = order.shape[0]
    m = cloud.shape[0]
    words = compat.shape[3]
    need = n - n_hidden
    assign = np.full(n_model, -1, dtype=np.int64)
    used = np.zeros(words, dtype=np.uint64)
    ptr = np.zeros(n + 1, dtype=np.int64)
    dom = np.empty((n + 1, n_model, words), dtype=np.uint64)
    dom[0] = compat[0, 0, 0]  # all candidates (compat[a, a] is never narrowed)
    nsol = 0
    status = 0
    n_on = 0
    level = 0
    while level >= 0:
        mk = order[level]
        if assign[mk] >= 0:
            used[assign[mk] >> 6] &= ~_bit(assign[mk])
            assign[mk] = -1
            n_on -= 1
        c = ptr[level]
        advanced = False
        while c < m:
            b = _bit(c)
            w = c >> 6
            if (dom[level, mk, w] & b) and not (used[w] & b):
                assign[mk] = c
                nodes += 1
                ok = True
                for j in range(lvl_ptr[level], lvl_ptr[level + 1]):
                    kd = kinds[j]
                    if kd == 2 or kd == 4 or kd == 7 or kd == 17:
                        continue  # two-marker classifiers already narrowed dom (pair_compat)
                    a0 = assign[idx[j, 0]]
                    a1 = assign[idx[j, 1]]
                    a2 = assign[idx[j, 2]]
                    a3 = assign[idx[j, 3]]
                    if a0 < 0 or a1 < 0 or a2 < 0 or a3 < 0:
                        continue  # reads a hidden marker: not evaluated
                    v = feature_value(kd, cloud, a0, a1, a2, a3)
                    if not (v > lo[j] and v < hi[j]):
                        ok = False
                        break
                if ok:
                    used[w] |= b
                    n_on += 1
                    feasible = _forward(dom, level, order, mk, c, compat, used)
                    if n_on + feasible >= need:
                        ptr[level] = c + 1
                        advanced = True
                        break
                    used[w] &= ~b
                    n_on -= 1
                assign[mk] = -1
            c += 1
        if not advanced and c == m and level + 1 - n_on <= n_hidden:
            nodes += 1
            ptr[level] = m + 1  # hidden: the last option at this level
            feasible = _forward(dom, level, order, mk, -1, compat, used)
            advanced = n_on + feasible >= need
        if not advanced:
            ptr[level] = 0
            level -= 1
            continue
        if level == n - 1:
            if nsol >= max_solutions:
                status |= TRUNCATED_SOLUTIONS
                break
            for k in range(n):
                solutions[nsol, k] = assign[order[k]]
            _leaf_support(assign, order, idx, support[nsol])
            nsol += 1
            if nodes >= max_nodes:
                status |= TRUNCATED_NODES
                break
            continue
        if nodes >= max_nodes:
            status |= TRUNCATED_NODES
            break
        level += 1
        ptr[level] = 0
    return nsol, nodes, status


@njit(cache=True)
def search_occluded(
    cloud: np.ndarray,
    order: np.ndarray,
    lvl_ptr: np.ndarray,
    kinds: np.ndarray,
    idx: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    n_model: int,
    max_hidden: int,
    max_solutions: int,
    max_nodes: int,
    solutions: np.ndarray,
    support: np.ndarray,
) -> tuple[int, int, int, int]:
    """Tree search where a marker may also be hidden (-1): the maximal labellings of an occluded frame.

    A weak classifier is checked only when none of its markers is hidden (classifiers of level L read
    markers of levels <= L only, all decided there, so assign == -1 means hidden). The number of hidden
    markers is deepened from its lower bound max(n - m, 0) to ``max_hidden``; the first count with any
    labelling is the maximal one, and every labelling there is kept (up to ``max_solutions``; beyond:
    TRUNCATED_SOLUTIONS). Within a count, real candidates are tried before "hidden", each marker's
    candidates are narrowed by the two-marker classifiers to markers already assigned
    (:func:`pair_compat`; those classifiers are then not evaluated again), and a branch is cut when the
    assigned markers plus what is still assignable (later markers with a free candidate left, free
    candidates some later marker may take) cannot reach the count. ``support`` (max_solutions, n): per
    marker, the weak classifiers evaluated that read it (0 when hidden): how firmly it is pinned down.

    Returns (n_solutions, assigned markers per solution (-1: none within max_hidden), nodes, status).
    """
    n = order.shape[0]
    m = cloud.shape[0]
    if n == 0 or m == 0:  # nothing to label (and no candidate row for the domains to start from)
        return 0, -1, 0, 0
    compat = pair_compat(cloud, kinds, idx, lo, hi, n_model)
    nodes = 0
    for h in range(max(n - m, 0), min(max_hidden, n) + 1):
        nsol, nodes, status = _search_hidden(cloud, order, lvl_ptr, kinds, idx, lo, hi, n_model, h,
                                             max_solutions, max_nodes, compat, solutions, support, nodes)
        if nsol > 0 or status & TRUNCATED_NODES:
            return nsol, (n - h) if nsol > 0 else -1, nodes, status
    return 0, -1, nodes, 0


@njit(cache=True)
def search_occluded_many(
    points: np.ndarray,
    offsets: np.ndarray,
    order: np.ndarray,
    lvl_ptr: np.ndarray,
    kinds: np.ndarray,
    idx: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    n_model: int,
    max_hidden: int,
    max_solutions: int,
    max_nodes: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`search_occluded` on every frame of a batch (frame f = points[offsets[f]:offsets[f+1]]).

    Returns (solutions (F, S, n), support (F, S, n), n_solutions (F,), best (F,), nodes (F,), status (F,)).
    """
    n_frames = offsets.shape[0] - 1
    n = order.shape[0]
    sols = np.full((n_frames, max_solutions, n), -1, dtype=np.int64)
    sup = np.zeros((n_frames, max_solutions, n), dtype=np.int64)
    nsol = np.zeros(n_frames, dtype=np.int64)
    best = np.zeros(n_frames, dtype=np.int64)
    nodes = np.zeros(n_frames, dtype=np.int64)
    status = np.zeros(n_frames, dtype=np.int64)
    for f in range(n_frames):
        cloud = points[offsets[f] : offsets[f + 1]]
        a, b, c, d = search_occluded(cloud, order, lvl_ptr, kinds, idx, lo, hi, n_model, max_hidden,
                                     max_solutions, max_nodes, sols[f], sup[f])
        nsol[f] = a
        best[f] = b
        nodes[f] = c
        status[f] = d
    return sols, sup, nsol, best, nodes, status
