"""Compiled kernels: the geometric functions of Table 4.1 for one point set, and the tree search.

They live in one module on purpose: numba's on-disk cache keys each function on its own source file, so
a kernel inlined from another module would keep running a stale copy after that module changed.

Tree search (thesis §4.4.2): markers are assigned in a fixed order; each weak classifier is checked at
the level where its last marker gets assigned, and the first one that fails prunes the whole branch.
Candidates may outnumber markers (ghosts, other body markers): any candidate may go to any marker, each
at most once.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numba import njit, types
from numba.cpython.unsafe.numbers import trailing_zeros
from numba.extending import intrinsic


@njit(cache=True, inline="always")
def _norm3(x: float, y: float, z: float) -> float:
    return (x * x + y * y + z * z) ** 0.5


class FeatureKind(IntEnum):
    """The geometric functions g1..g9 of thesis Table 4.1 (see ``mocaplabel.geometry`` for the values).

    Arrays and model files store the plain numbers; the compiled kernels below branch on those numbers
    (``if kind == 2`` is ``FeatureKind.DIST``) because numba folds an int literal, not an enum member."""

    ANGLE = 1  # g1: angle at A between AB and AC
    DIST = 2  # g2: |AB|
    SEG_RATIO = 3  # g3: 2(|AB|-|CD|)/(|AB|+|CD|)
    HEIGHT_DIFF = 4  # g4: A_z - B_z
    DIST_RATIO = 5  # g5: |AB| / |AC|
    SEG_ANGLE = 6  # g6: angle between AB and CD
    VERT_ANGLE = 7  # g7: angle between AB and the vertical
    TRI_AREA = 8  # g8: area of ABC
    TRI_NORMAL_Z = 9  # g9: vertical component of AB x AC


ANGLE_KINDS = (FeatureKind.ANGLE, FeatureKind.SEG_ANGLE, FeatureKind.VERT_ANGLE)
PAIR_KINDS = (FeatureKind.DIST, FeatureKind.HEIGHT_DIFF, FeatureKind.VERT_ANGLE)  # read two markers
COSINE_KIND_OFFSET = 10  # kind 11, 16, 17: the cosine of g1, g6, g7 (search plans avoid arccos)


def cosine_plan(
    kinds: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rewrite angle classifiers (g1, g6, g7) as intervals on the cosine: arccos is monotonic, so
    lo < angle < hi  <=>  cos(hi) < cos(angle) < cos(lo), and the hot loop skips an arccos per check."""
    kinds = kinds.copy()
    lo2, hi2 = lo.copy(), hi.copy()
    ang = np.isin(kinds, ANGLE_KINDS)
    kinds[ang] += COSINE_KIND_OFFSET
    a_lo, a_hi = lo[ang], hi[ang]
    lo2[ang] = np.where(a_hi >= np.pi, -2.0, np.cos(np.clip(a_hi, 0.0, np.pi)))
    hi2[ang] = np.where(a_lo < 0.0, 2.0, np.cos(np.clip(a_lo, 0.0, np.pi)))
    empty = (a_lo >= np.pi) | (a_hi <= 0.0)  # no angle in [0, pi] lies inside: reject everything
    lo2[np.flatnonzero(ang)[empty]] = 2.0
    hi2[np.flatnonzero(ang)[empty]] = -2.0
    return kinds, lo2, hi2


@njit(cache=True, inline="always")
def feature_value(kind: int, cloud: np.ndarray, ia: int, ib: int, ic: int, id_: int) -> float:
    """g_kind on candidates ia..id_ of one canonical cloud (m, 3); the solver's inner loop (inlined into
    the searches: the occlusion search runs ~3 % faster without the call).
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
_FEWER_HIDDEN = 4  # internal to the occlusion search: a speculative count was too high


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
_SENTINEL = _ONE << np.uint64(63)  # never a candidate where the pair-consistency pass runs (m < 64)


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
def _leaf_support_mask(unassigned: np.uint64, reads: np.ndarray, prio: np.ndarray, out: np.ndarray) -> None:
    """:func:`_leaf_support` from bitsets (n_model <= 64): out[prio[x]] = classifiers reading no marker of
    ``unassigned`` that read x (prio[x]: x's place in the solver's order)."""
    for k in range(out.shape[0]):
        out[k] = 0
    for j in range(reads.shape[0]):
        r = reads[j]
        if r & unassigned:
            continue
        while r:
            out[prio[_ctz(r)]] += 1
            r &= r - _ONE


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
                    feasible = _forward(dom, np.int64(level), order, mk, c, compat, used)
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
            # typed arguments, not literals (see _occluded_frame)
            feasible = _forward(dom, np.int64(level), order, mk, np.int64(-1), compat, used)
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


# ------------------------------------------------- occlusion search: dynamic order (n_model <= 64)
# The static search above fixes the marker order; with markers hidden, a marker late in that order is
# often narrowed by few assigned ones and tried against many candidates that a 3-4 marker classifier then
# rejects. The search below picks, at every node, the undecided marker with the fewest free candidates
# left (most constrained first; ties: the solver's order), and checks a classifier as soon as its last
# marker is assigned, whatever the order: per marker a bitset over the 3-4 marker classifiers that read
# it, and "every other marker assigned" is one AND with the bitsets of the markers that are not. Every
# labelling is still checked against exactly the classifiers whose markers it all assigns (pairs through
# the table), so the labellings found are the same; only the order they are found in and the node count
# change (median nodes at 4 hidden + 2 ghosts: 11.7k -> 5.5k).
@intrinsic
def _ctpop(typingctx, x):  # type: ignore[no-untyped-def]
    """Population count of an unsigned 64-bit word (LLVM ctpop: one instruction on current CPUs)."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        return builder.zext(builder.ctpop(args[0]), context.get_value_type(sig.return_type))

    return types.int64(x), codegen


@njit(cache=True, inline="always")
def _ctz(x: np.uint64) -> int:
    """Index of the lowest set bit (x != 0)."""
    return np.int64(trailing_zeros(x))


@njit(cache=True, inline="always")
def _is_pair_kind(kd: int) -> bool:
    return kd == 2 or kd == 4 or kd == 7 or kd == 17


@njit(cache=True)
def occlusion_tables(order: np.ndarray, kinds: np.ndarray, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     n_model: int) -> tuple:
    """The plan split once per batch: (q_kind, q_idx, q_lo, q_hi, prio, p_kind, p_swap, p_lo, p_hi, g_a,
    g_b, g_ptr).

    q_*: the classifiers the search evaluates (not g2/g4/g7; which of them each marker reads:
    :func:`marker_tables`); prio[y]: y's place in the solver's order (MRV ties). p_*/g_*: the
    two-marker classifiers grouped by marker pair g_a[g] < g_b[g] (rows g_ptr[g]:g_ptr[g+1], a distance
    first when the pair has one, the most selective kind); p_swap: the classifier reads (g_b, g_a).
    Two-marker kinds reading one marker twice are neither checked nor tabled, as in :func:`pair_compat`
    and :func:`_search_hidden`."""
    n = order.shape[0]
    cnt = 0
    for j in range(kinds.shape[0]):
        if not _is_pair_kind(kinds[j]):
            cnt += 1
    q_kind = np.empty(cnt, dtype=np.int64)
    q_idx = np.empty((cnt, 4), dtype=np.int64)
    q_lo = np.empty(cnt)
    q_hi = np.empty(cnt)
    t = 0
    for j in range(kinds.shape[0]):
        if _is_pair_kind(kinds[j]):
            continue
        q_kind[t] = kinds[j]
        q_lo[t] = lo[j]
        q_hi[t] = hi[j]
        for s in range(4):
            q_idx[t, s] = idx[j, s]
        t += 1
    prio = np.full(n_model, n_model + 1, dtype=np.int64)
    for k in range(n):
        prio[order[k]] = k
    n_pair = 0
    for j in range(kinds.shape[0]):
        if _is_pair_kind(kinds[j]) and idx[j, 0] != idx[j, 1]:
            n_pair += 1
    key = np.empty(n_pair, dtype=np.int64)
    sel = np.empty(n_pair, dtype=np.int64)
    t = 0
    for j in range(kinds.shape[0]):
        if _is_pair_kind(kinds[j]) and idx[j, 0] != idx[j, 1]:
            a = min(idx[j, 0], idx[j, 1])
            b = max(idx[j, 0], idx[j, 1])
            key[t] = (a * n_model + b) * 2 + (0 if kinds[j] == 2 else 1)
            sel[t] = j
            t += 1
    srt = np.argsort(key, kind="mergesort")
    p_kind = np.empty(n_pair, dtype=np.int64)
    p_swap = np.zeros(n_pair, dtype=np.bool_)
    p_lo = np.empty(n_pair)
    p_hi = np.empty(n_pair)
    g_a = np.empty(n_pair, dtype=np.int64)
    g_b = np.empty(n_pair, dtype=np.int64)
    g_ptr = np.zeros(n_pair + 1, dtype=np.int64)
    n_group = 0
    last = -1
    for t in range(n_pair):
        j = sel[srt[t]]
        a = min(idx[j, 0], idx[j, 1])
        b = max(idx[j, 0], idx[j, 1])
        if a * n_model + b != last:
            g_a[n_group] = a
            g_b[n_group] = b
            g_ptr[n_group] = t
            n_group += 1
            last = a * n_model + b
        p_kind[t] = kinds[j]
        p_swap[t] = idx[j, 0] != a
        p_lo[t] = lo[j]
        p_hi[t] = hi[j]
    g_ptr[n_group] = n_pair
    return (q_kind, q_idx, q_lo, q_hi, prio, p_kind, p_swap, p_lo, p_hi, g_a[:n_group].copy(),
            g_b[:n_group].copy(), g_ptr[: n_group + 1].copy())


@njit(cache=True)
def marker_tables(q_idx: np.ndarray, idx: np.ndarray, n_model: int) -> tuple:
    """Per marker x, the searched classifiers that read it: (xlist (n_model, L), xmask (n_model, n_model,
    xw), xvalid (n_model, xw), reads (P,)). xlist[x, k] is the k-th such classifier (ascending),
    xmask[x, y] the bits k whose classifier also reads y != x, xvalid[x] the bits k in use. The search
    asks "which of x's classifiers read no unassigned marker but x" each time it enters a depth; over x's
    own ~200 classifiers that is a few words per marker instead of every classifier's word (5 % of the
    search's time at 4 + 2). reads[j]: the markers classifier j of the whole plan (``idx``) reads, for
    :func:`_leaf_support_mask`."""
    nq = q_idx.shape[0]
    cnt = np.zeros(n_model, dtype=np.int64)
    for j in range(nq):
        seen = np.uint64(0)
        for s in range(4):
            y = q_idx[j, s]
            if not seen & _bit(y):
                seen |= _bit(y)
                cnt[y] += 1
    width = max(1, cnt.max()) if n_model else 1
    xw = (width + 63) // 64
    xlist = np.zeros((n_model, width), dtype=np.int64)
    xmask = np.zeros((n_model, n_model, xw), dtype=np.uint64)
    xvalid = np.zeros((n_model, xw), dtype=np.uint64)
    fill = np.zeros(n_model, dtype=np.int64)
    for j in range(nq):
        seen = np.uint64(0)
        for s in range(4):
            seen |= _bit(q_idx[j, s])
        rest = seen
        while rest:
            x = _ctz(rest)
            rest &= rest - _ONE
            k = fill[x]
            fill[x] += 1
            xlist[x, k] = j
            xvalid[x, k >> 6] |= _bit(k)
            others = seen & ~_bit(x)
            while others:
                y = _ctz(others)
                others &= others - _ONE
                xmask[x, y, k >> 6] |= _bit(k)
    reads = np.zeros(idx.shape[0], dtype=np.uint64)
    for j in range(idx.shape[0]):
        for s in range(4):
            reads[j] |= _bit(idx[j, s])
    return xlist, xmask, xvalid, reads


@njit(cache=True)
def pair_table(cloud: np.ndarray, p_kind: np.ndarray, p_swap: np.ndarray, p_lo: np.ndarray, p_hi: np.ndarray,
               g_a: np.ndarray, g_b: np.ndarray, g_ptr: np.ndarray, compat: np.ndarray, vals: np.ndarray,
               ok: np.ndarray) -> None:
    """:func:`pair_compat` into ``compat`` (n_model, n_model, >= m, words), bit for bit, ~10x faster: the
    g2/g4/g7 values of every ordered candidate pair are computed once per frame as :func:`feature_value`
    does (vals (6, m * m): |AB|, A_z - B_z, cos to the vertical, then the same for BA), and each
    classifier's interval test runs over all pairs at once (a branch-free loop the compiler vectorises;
    the intervals are wide: a distance one passes ~85 % of pairs, so testing first and packing bits once
    per marker pair beats testing pair by pair; both orders of each pair are tested, so that both
    directions pack from contiguous rows). ``ok``: uint64 scratch of at least 2 * m * m."""
    m = cloud.shape[0]
    mm = m * m
    words = compat.shape[3]
    n_model = compat.shape[0]
    for w in range(words):
        k = min(64, m - 64 * w)
        word = _ALL if k == 64 else (_ONE << np.uint64(k)) - _ONE
        for a in range(n_model):
            for b in range(n_model):
                for c in range(m):
                    compat[a, b, c, w] = word
    for ca in range(m):
        for cb in range(m):
            e = ca * m + cb
            et = cb * m + ca
            if ca == cb:  # NaN fails every test; the diagonal bit is set below (as pair_compat leaves it)
                for q in range(6):
                    vals[q, e] = np.nan
                continue
            ux = cloud[cb, 0] - cloud[ca, 0]
            uy = cloud[cb, 1] - cloud[ca, 1]
            uz = cloud[cb, 2] - cloud[ca, 2]
            nrm = _norm3(ux, uy, uz)
            c = uz / nrm if nrm > 0 else np.nan
            if c == c:
                c = min(1.0, max(-1.0, c))
            vals[0, e] = nrm
            vals[1, e] = -uz
            vals[2, e] = c
            vals[3, et] = nrm
            vals[4, et] = -uz
            vals[5, et] = c
    for g in range(g_a.shape[0]):
        a = g_a[g]
        b = g_b[g]
        for e in range(2 * mm):
            ok[e] = 1
        for t in range(g_ptr[g], g_ptr[g + 1]):
            kd = p_kind[t]
            lo = p_lo[t]
            hi = p_hi[t]
            if kd == 2 or kd == 4 or kd == 17:
                q = 0 if kd == 2 else 1 if kd == 4 else 2
                row = vals[q + (3 if p_swap[t] else 0)]
                rowt = vals[q + (0 if p_swap[t] else 3)]  # the same values with the pair's order swapped
                for e in range(mm):
                    v = row[e]
                    ok[e] &= np.uint64((v > lo) & (v < hi))
                for e in range(mm):
                    v = rowt[e]
                    ok[mm + e] &= np.uint64((v > lo) & (v < hi))
            else:  # kind 7 outside a cosine plan: the generic value
                for ca in range(m):
                    for cb in range(m):
                        if ca != cb:
                            x = cb if p_swap[t] else ca
                            y = ca if p_swap[t] else cb
                            v = feature_value(kd, cloud, x, y, x, x)
                            if not (v > lo and v < hi):
                                ok[ca * m + cb] = 0
                                ok[mm + cb * m + ca] = 0
        for w in range(words):  # bits packed a word at a time, without branches
            lo_c = w << 6
            hi_c = min(m, lo_c + 64)
            for ca in range(m):
                row_ab = np.uint64(0)
                row_ba = np.uint64(0)
                for cb in range(lo_c, hi_c):
                    sh = np.uint64(cb - lo_c)
                    row_ab |= ok[ca * m + cb] << sh  # (a = ca, b = cb) passes
                    row_ba |= ok[mm + ca * m + cb] << sh  # (a = cb, b = ca) passes
                if ca >> 6 == w:  # the candidate itself: never narrowed, never free
                    row_ab |= _bit(ca)
                    row_ba |= _bit(ca)
                compat[a, b, ca, w] = row_ab
                compat[b, a, ca, w] = row_ba


@njit(cache=True, inline="always")
def _narrow_select(dom: np.ndarray, d: int, und: np.uint64, used: np.ndarray, prio: np.ndarray,
                   compat: np.ndarray, x: int, c: int) -> tuple[int, int]:
    """dom[d + 1] for the undecided markers ``und`` (narrowed by x = c; c < 0: x hidden); returns the
    marker to decide next (fewest free candidates, ties by ``prio``) and how many more markers can still
    be assigned at most: min(undecided markers with a free candidate, free candidates one may take)."""
    words = used.shape[0]
    best = -1
    best_cnt = 1 << 30
    feasible = 0
    if words == 1:
        union = np.uint64(0)
        free = ~used[0]
        rest = und
        while rest:
            y = _ctz(rest)
            rest &= rest - _ONE
            dd = dom[d, y, 0]
            if c >= 0:
                dd &= compat[x, y, c, 0]
            dom[d + 1, y, 0] = dd
            dd &= free
            union |= dd
            k = _ctpop(dd)
            if k > 0:
                feasible += 1
            if k < best_cnt or (k == best_cnt and prio[y] < prio[best]):
                best = y
                best_cnt = k
        return best, min(feasible, _ctpop(union))
    reach = 0
    rest = und
    while rest:
        y = _ctz(rest)
        rest &= rest - _ONE
        k = 0
        for w in range(words):
            dd = dom[d, y, w]
            if c >= 0:
                dd &= compat[x, y, c, w]
            dom[d + 1, y, w] = dd
            k += _ctpop(dd & ~used[w])
        if k > 0:
            feasible += 1
        if k < best_cnt or (k == best_cnt and prio[y] < prio[best]):
            best = y
            best_cnt = k
    for w in range(words):
        union = np.uint64(0)
        rest = und
        while rest:
            y = _ctz(rest)
            rest &= rest - _ONE
            union |= dom[d + 1, y, w] & ~used[w]
        reach += _ctpop(union)
    return best, min(feasible, reach)


@njit(cache=True, inline="always")
def _narrow_only(dom: np.ndarray, d: int, und: np.uint64, used: np.ndarray, compat: np.ndarray, x: int,
                 c: int) -> int:
    """:func:`_narrow_select` without choosing the next marker (one word of candidates), for when
    :func:`_pair_consistent` follows and chooses it; dom[d + 1] keeps free candidates only."""
    free = ~used[0]
    feasible = 0
    union = np.uint64(0)
    rest = und
    while rest:
        y = _ctz(rest)
        rest &= rest - _ONE
        dd = dom[d, y, 0] & free
        if c >= 0:
            dd &= compat[x, y, c, 0]
        dom[d + 1, y, 0] = dd
        union |= dd
        if dd:
            feasible += 1
    return min(feasible, _ctpop(union))


@njit(cache=True)
def _pair_consistent(dom: np.ndarray, d1: int, und: np.uint64, prio: np.ndarray, compt: np.ndarray, r: int,
                     tested: np.ndarray) -> tuple[int, int]:
    """Arc consistency on the two-marker tables once at most ``r`` (0 or 1) more undecided markers may be
    hidden (fewer than 64 candidates; dom[d1] holds free candidates only, as :func:`_narrow_only` leaves
    it): every undecided marker but r must then be assigned, so a candidate c of y is dropped from
    dom[d1, y] when more than r other undecided markers have no candidate left that is compatible with
    y = c. One pass, marker after marker, each seeing the domains already narrowed before it. ``compt``
    (n_model, >= m, n_model): compt[y, c, z] = compat[y, z, c] plus bit 63, the sentinel, so that the test
    of one candidate against every marker is one branch-free loop over ``tested`` (n_model,): an
    undecided marker's domain, or the sentinel alone for a marker not tested against (assigned, hidden, y
    itself), which then never lacks. At 4 hidden + 2 ghosts this halves the search's nodes: with the
    budget spent, a partial labelling whose undecided markers cannot be completed pairwise is otherwise
    found out only levels deeper. Returns (the marker to decide next, as :func:`_narrow_select` picks it;
    markers whose domain is now empty)."""
    n_model = compt.shape[2]
    for i in range(n_model):
        tested[i] = _SENTINEL
    rest = und
    while rest:
        y = _ctz(rest)
        rest &= rest - _ONE
        tested[y] = dom[d1, y, 0]
    best = -1
    best_cnt = 1 << 30
    empty = 0
    limit = np.uint64(r)
    rest = und
    while rest:
        y = _ctz(rest)
        rest &= rest - _ONE
        dy = tested[y]
        tested[y] = _SENTINEL  # not tested against itself
        cand = dy
        while cand:
            c = _ctz(cand)
            cand &= cand - _ONE
            keep = ~_bit(c)
            lack = np.uint64(0)
            for i in range(n_model):
                lack += np.uint64((compt[y, c, i] & tested[i] & keep) == 0)
            if lack > limit:
                dy &= keep
        tested[y] = dy
        dom[d1, y, 0] = dy
        k = _ctpop(dy)
        if k == 0:
            empty += 1
        if k < best_cnt or (k == best_cnt and prio[y] < prio[best]):
            best = y
            best_cnt = k
    return best, empty


@njit(cache=True)
def _transpose_table(compat: np.ndarray, compt: np.ndarray) -> None:
    """compt[y, c, z] = compat[y, z, c, 0] | the sentinel (fewer than 64 candidates): the layout of
    :func:`_pair_consistent`."""
    n_model = compat.shape[0]
    for y in range(n_model):
        for z in range(n_model):
            for c in range(compat.shape[2]):
                compt[y, c, z] = compat[y, z, c, 0] | _SENTINEL


@njit(cache=True)
def _search_dynamic(cloud: np.ndarray, order: np.ndarray, tables: tuple, mt: tuple, idx: np.ndarray,
                    n_hidden: int,
                    max_solutions: int, max_nodes: int, compat: np.ndarray, dom: np.ndarray, newc: np.ndarray,
                    blk: np.ndarray, sel: np.ndarray, assign: np.ndarray, used: np.ndarray, ptr: np.ndarray,
                    solutions: np.ndarray, support: np.ndarray, nodes: int,
                    stop_if_fewer: bool, tested: np.ndarray, compt: np.ndarray,
                    pin: np.ndarray) -> tuple[int, int, int]:
    """:func:`_search_hidden` with the most constrained undecided marker decided next (n_model <= 64).
    ``solutions`` rows are still in the solver's order; scratch arrays are the caller's (no allocation).
    ``stop_if_fewer``: give up (status _FEWER_HIDDEN) at the first labelling hiding fewer than n_hidden.
    ``pin`` (n_model,): a candidate a marker is restricted to (or hidden), -1 free; a pinned candidate is
    no other marker's. Pinned markers have one candidate, so they are decided first and narrow the rest
    through the pair tables (a partial assignment the trial already knows)."""
    q_kind, q_idx, q_lo, q_hi, prio = tables[0], tables[1], tables[2], tables[3], tables[4]
    xlist, xmask, xvalid, reads = mt
    xw = xvalid.shape[1]
    n = order.shape[0]
    n_model = compat.shape[0]
    m = cloud.shape[0]
    words = used.shape[0]
    need = n - n_hidden
    for k in range(n_model):
        assign[k] = -1
    for w in range(words):
        used[w] = 0
    und = np.uint64(0)  # undecided markers
    for k in range(n):
        und |= _bit(order[k])
    for y in range(pin.shape[0]):  # used holds the pinned candidates for a moment
        if pin[y] >= 0:
            used[pin[y] >> 6] |= _bit(pin[y])
    for y in range(n_model):
        for w in range(words):
            if pin[y] >= 0:
                dom[0, y, w] = _bit(pin[y]) if pin[y] >> 6 == w else np.uint64(0)
            else:  # all candidates (compat[a, a] is never narrowed) but the pinned ones
                dom[0, y, w] = compat[0, 0, 0, w] & ~used[w]
    for w in range(words):
        used[w] = 0
    others = np.uint64(0)  # markers not assigned: with und, the ones whose classifiers cannot complete
    for y in range(n_model):
        others |= _bit(y)
    depth_of = sel[n + 1:]  # depth each assigned marker was decided at (read only while assigned)
    nsol = 0
    status = 0
    n_on = 0
    d = 0
    best0 = -1
    best_cnt = 1 << 30
    for k in range(n):  # the fewest candidates (a pinned marker), ties (no pin): the solver's first marker
        y = order[k]
        cnt = 0
        for w in range(words):
            cnt += _ctpop(dom[0, y, w])
        if best0 < 0 or cnt < best_cnt or (cnt == best_cnt and prio[y] < prio[best0]):
            best0 = y
            best_cnt = cnt
    sel[0] = best0
    ptr[0] = 0
    entering = True
    while d >= 0:
        x = sel[d]
        xb = _bit(x)
        if entering:  # classifiers x completes: read x, every other marker they read is assigned
            und &= ~xb
            for t in range(xw):
                blk[t] = 0
            rest = others & ~xb
            while rest:
                y = _ctz(rest)
                rest &= rest - _ONE
                for t in range(xw):
                    blk[t] |= xmask[x, y, t]
            for t in range(xw):
                newc[d, t] = xvalid[x, t] & ~blk[t]
            entering = False
        if assign[x] >= 0:
            used[assign[x] >> 6] &= ~_bit(assign[x])
            assign[x] = -1
            others |= xb
            n_on -= 1
        c = ptr[d]
        advanced = False
        while c < m:
            w = c >> 6
            avail = dom[d, x, w] & ~used[w] & (_ALL << np.uint64(c & 63))
            if avail == 0:
                c = min(m, (w + 1) << 6)
                continue
            c = (w << 6) + _ctz(avail)
            b = _bit(c)
            assign[x] = c
            nodes += 1
            ok = True
            for t in range(xw):
                bits = newc[d, t]
                while bits:
                    j = xlist[x, (t << 6) + _ctz(bits)]
                    bits &= bits - _ONE
                    v = feature_value(q_kind[j], cloud, assign[q_idx[j, 0]], assign[q_idx[j, 1]],
                                      assign[q_idx[j, 2]], assign[q_idx[j, 3]])
                    if not (v > q_lo[j] and v < q_hi[j]):
                        ok = False
                        # x = c contradicts markers that stay assigned below the depth the last of
                        # them was decided at: drop c from x's domain there (restored when that depth
                        # changes its choice), so sibling subtrees never try it again
                        dp = -1
                        for s in range(4):
                            y = q_idx[j, s]
                            if y != x and depth_of[y] > dp:
                                dp = depth_of[y]
                        for k in range(dp + 1, d + 1):
                            dom[k, x, w] &= ~b
                        break
                if not ok:
                    break
            if ok:
                used[w] |= b
                n_on += 1
                spare = n_hidden - (d + 1 - n_on)  # how many more markers may still be hidden
                if spare <= 1 and m < 64 and und:
                    feasible = _narrow_only(dom, d, und, used, compat, x, c)
                    if n_on + feasible >= need:
                        nxt, empty = _pair_consistent(dom, d + 1, und, prio, compt, spare, tested)
                        if empty > spare:
                            feasible = -n
                else:
                    nxt, feasible = _narrow_select(dom, d, und, used, prio, compat, x, c)
                if n_on + feasible >= need:
                    depth_of[x] = d
                    others &= ~xb
                    ptr[d] = c + 1
                    sel[d + 1] = nxt
                    advanced = True
                    break
                used[w] &= ~b
                n_on -= 1
            assign[x] = -1
            c += 1
        if not advanced and c == m and d + 1 - n_on <= n_hidden:
            nodes += 1
            ptr[d] = m + 1  # hidden: the last option at this depth
            spare = n_hidden - (d + 1 - n_on)
            if spare <= 1 and m < 64 and und:
                feasible = _narrow_only(dom, d, und, used, compat, x, -1)
                if n_on + feasible >= need:
                    nxt, empty = _pair_consistent(dom, d + 1, und, prio, compt, spare, tested)
                    if empty > spare:
                        feasible = -n
            else:
                nxt, feasible = _narrow_select(dom, d, und, used, prio, compat, x, -1)
            sel[d + 1] = nxt
            advanced = n_on + feasible >= need
        if not advanced:
            und |= xb
            ptr[d] = 0
            d -= 1
            continue
        if d == n - 1:
            if stop_if_fewer and n - n_on < n_hidden:
                status |= _FEWER_HIDDEN
                break
            if nsol >= max_solutions:
                status |= TRUNCATED_SOLUTIONS
                break
            for k in range(n):
                solutions[nsol, k] = assign[order[k]]
            _leaf_support_mask(others, reads, prio, support[nsol])
            nsol += 1
            if nodes >= max_nodes:
                status |= TRUNCATED_NODES
                break
            continue
        if nodes >= max_nodes:
            status |= TRUNCATED_NODES
            break
        d += 1
        ptr[d] = 0
        entering = True
    return nsol, nodes, status


@njit(cache=True)
def _occluded_frame(cloud: np.ndarray, order: np.ndarray, lvl_ptr: np.ndarray, kinds: np.ndarray,
                    idx: np.ndarray, lo: np.ndarray, hi: np.ndarray, n_model: int, max_hidden: int,
                    max_solutions: int, max_nodes: int, solutions: np.ndarray, support: np.ndarray,
                    tables: tuple, mt: tuple, compat: np.ndarray, vals: np.ndarray, ok: np.ndarray,
                    dom: np.ndarray, newc: np.ndarray, blk: np.ndarray, sel: np.ndarray, assign: np.ndarray,
                    used: np.ndarray, ptr: np.ndarray, guess: int, tested: np.ndarray,
                    compt_all: np.ndarray, pin: np.ndarray) -> tuple[int, int, int, int]:
    """:func:`search_occluded` on one frame with the batch's tables and scratch arrays.

    ``guess`` (-1: none), the previous frame's hidden count, is searched first: the search at a count
    finds every labelling hiding at most that many, so if it ends with labellings that all hide exactly
    ``guess``, no smaller count has any and they are the answer, the same as deepening would give; if it
    ends with none, every count up to ``guess`` is empty and deepening resumes above it; at the first
    labelling hiding fewer (or more labellings than kept, or the node budget spent), deepening restarts
    from the bottom as usual, with that try's nodes not charged to the budget: the first try never makes
    a frame run out of budget that deepening alone would finish. In a stream the count rarely changes
    between frames; the empty counts below it cost ~20 % of nodes."""
    n = order.shape[0]
    m = cloud.shape[0]
    if n == 0 or m == 0:  # nothing to label (and no candidate row for the domains to start from)
        return 0, -1, 0, 0
    words = max(1, (m + 63) // 64)
    cp = compat[:, :, :m, :words]
    pair_table(cloud, tables[5], tables[6], tables[7], tables[8], tables[9], tables[10], tables[11], cp,
               vals, ok)
    compt = compt_all  # rows c < m in use; unsliced, so the compiler sees a contiguous last axis
    if m < 64:
        _transpose_table(cp, compt)
    nodes = 0
    spent = 0  # nodes of a discarded first try: reported, not charged to the budget
    h0 = max(n - m, 0)
    h1 = min(max_hidden, n)
    # Arguments to other kernels are typed (np.int64, np.bool_), never bare literals: numba compiles a
    # callee once more for each literal value it is called with (-1, 0, True, False), and these searches
    # are most of a cold compile (on an empty cache _search_dynamic compiled 3 times and _occluded_frame
    # twice, now once each: the occlusion-search labelling path 122 -> 83 CPU s, benchmarks/results/suite.md)
    if n_model <= 64 and h0 < guess <= h1:
        nsol, nodes, status = _search_dynamic(cloud, order, tables, mt, idx, guess, max_solutions, max_nodes,
                                              cp, dom[:, :, :words], newc, blk, sel, assign, used[:words],
                                              ptr, solutions, support, np.int64(nodes), np.bool_(True),
                                              tested, compt, pin)
        if status == 0 and nsol > 0:
            return nsol, n - guess, nodes, 0
        if status == 0:  # nothing hides <= guess: what deepening would have spent up to here, at most
            h0 = guess + 1
        else:  # fewer hidden, more labellings than kept or out of budget: deepen from the bottom afresh
            for k in range(nsol):
                solutions[k, :] = -1
                support[k, :] = 0
            spent = nodes
            nodes = 0
    for h in range(h0, h1 + 1):
        if n_model <= 64:
            nsol, nodes, status = _search_dynamic(cloud, order, tables, mt, idx, h, max_solutions, max_nodes,
                                                  cp, dom[:, :, :words], newc, blk, sel, assign,
                                                  used[:words], ptr, solutions, support, np.int64(nodes),
                                                  np.bool_(False), tested, compt, pin)
        else:
            nsol, nodes, status = _search_hidden(cloud, order, lvl_ptr, kinds, idx, lo, hi, n_model, h,
                                                 max_solutions, max_nodes, cp, solutions, support, nodes)
        if nsol > 0 or status & TRUNCATED_NODES:
            return nsol, (n - h) if nsol > 0 else -1, nodes + spent, status
    return 0, -1, nodes + spent, 0


@njit(cache=True)
def _scratch(n: int, n_model: int, m_max: int, class_words: int) -> tuple:
    """Work arrays for frames of up to ``m_max`` candidates, made once per batch: compat, vals, ok, dom,
    newc, blk, sel, assign, used, ptr, tested, compt."""
    words = max(1, (m_max + 63) // 64)
    u64 = np.uint64
    return (np.empty((n_model, n_model, m_max, words), dtype=u64), np.empty((6, m_max * m_max)),
            np.empty(2 * m_max * m_max, dtype=u64),
            np.empty((n + 1, n_model, words), dtype=u64), np.empty((n + 1, class_words), dtype=u64),
            np.empty(class_words, dtype=u64), np.empty(n + 1 + n_model, dtype=np.int64),
            np.empty(n_model, dtype=np.int64), np.empty(words, dtype=u64), np.empty(n + 1, dtype=np.int64),
            np.empty(n_model, dtype=u64), np.empty((n_model, m_max, n_model), dtype=u64))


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

    A weak classifier is checked only when none of its markers is hidden. The number of hidden markers is
    deepened from its lower bound max(n - m, 0) to ``max_hidden``; the first count with any labelling is
    the maximal one, and every labelling there is kept (up to ``max_solutions``; beyond:
    TRUNCATED_SOLUTIONS). Within a count, the undecided marker with the fewest free candidates is decided
    next (:func:`_search_dynamic`; the static order of :func:`_search_hidden` beyond 64 markers), real
    candidates before "hidden"; each marker's candidates are narrowed by the two-marker classifiers to
    markers already assigned (:func:`pair_table`; those classifiers are then not evaluated again), and a
    branch is cut when the assigned markers plus what is still assignable (undecided markers with a free
    candidate left, free candidates some undecided marker may take) cannot reach the count; once at most
    one more marker may be hidden, the undecided markers' domains are also made pairwise consistent with
    each other (:func:`_pair_consistent`). ``support``
    (max_solutions, n): per marker, the weak classifiers evaluated that read it (0 when hidden): how
    firmly it is pinned down. Rows of ``solutions``/``support`` follow ``order``.

    Returns (n_solutions, assigned markers per solution (-1: none within max_hidden), nodes, status).
    """
    tables = occlusion_tables(order, kinds, idx, lo, hi, n_model)
    mt = marker_tables(tables[1], idx, n_model)
    s = _scratch(order.shape[0], n_model, np.int64(max(1, cloud.shape[0])), mt[2].shape[1])
    return _occluded_frame(cloud, order, lvl_ptr, kinds, idx, lo, hi, n_model, max_hidden, max_solutions,
                           max_nodes, solutions, support, tables, mt, s[0], s[1], s[2], s[3], s[4], s[5],
                           s[6], s[7], s[8], s[9], np.int64(-1), s[10], s[11],
                           np.full(n_model, -1, dtype=np.int64))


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
    """:func:`search_occluded` on every frame of a batch (frame f = points[offsets[f]:offsets[f+1]]); the
    classifier tables and work arrays are made once for the batch.

    Returns (solutions (F, S, n), support (F, S, n), n_solutions (F,), best (F,), nodes (F,), status (F,)).
    """
    pins = np.full((offsets.shape[0] - 1, n_model), -1, dtype=np.int64)
    return search_occluded_pinned_many(points, offsets, pins, order, lvl_ptr, kinds, idx, lo, hi, n_model,
                                       max_hidden, max_solutions, max_nodes)


@njit(cache=True)
def search_occluded_pinned_many(
    points: np.ndarray,
    offsets: np.ndarray,
    pins: np.ndarray,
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
    """:func:`search_occluded_many` with a partial assignment per frame: pins[f, x] the candidate (index
    within frame f) marker x is restricted to, -1 free (n_model <= 64; beyond, pins are not applied).
    The maximal labellings found are those of the frame in which every pinned marker takes its candidate
    or is hidden."""
    n_frames = offsets.shape[0] - 1
    n = order.shape[0]
    sols = np.full((n_frames, max_solutions, n), -1, dtype=np.int64)
    sup = np.zeros((n_frames, max_solutions, n), dtype=np.int64)
    nsol = np.zeros(n_frames, dtype=np.int64)
    best = np.zeros(n_frames, dtype=np.int64)
    nodes = np.zeros(n_frames, dtype=np.int64)
    status = np.zeros(n_frames, dtype=np.int64)
    tables = occlusion_tables(order, kinds, idx, lo, hi, n_model)
    mt = marker_tables(tables[1], idx, n_model)
    m_max = 1
    for f in range(n_frames):
        m_max = max(m_max, offsets[f + 1] - offsets[f])
    s = _scratch(n, n_model, np.int64(m_max), mt[2].shape[1])
    guess = np.int64(-1)
    for f in range(n_frames):
        cloud = points[offsets[f] : offsets[f + 1]]
        a, b, c, d = _occluded_frame(cloud, order, lvl_ptr, kinds, idx, lo, hi, n_model, max_hidden,
                                     max_solutions, max_nodes, sols[f], sup[f], tables, mt, s[0], s[1], s[2],
                                     s[3], s[4], s[5], s[6], s[7], s[8], s[9], guess, s[10],
                                     s[11], pins[f])
        guess = n - b if b >= 0 and d == 0 else -1
        nsol[f] = a
        best[f] = b
        nodes[f] = c
        status[f] = d
    return sols, sup, nsol, best, nodes, status


# ------------------------------------------------- occlusion search: typicality and the decision, batched
@njit(cache=True, inline="always")
def _np_norm3(x: float, y: float, z: float) -> float:
    """|(x, y, z)| summed in the order numpy's ``linalg.norm`` reduces a length-3 axis."""
    return np.sqrt((x * x + y * y) + z * z)


@njit(cache=True, inline="always")
def _np_dot3(ax: float, ay: float, az: float, bx: float, by: float, bz: float) -> float:
    """a . b summed in the order numpy's ``einsum('...k,...k->...')`` sums a length-3 axis."""
    return (ax * bx + az * bz) + ay * by


@njit(cache=True, inline="always")
def _np_clip1(c: float) -> float:
    return c if c != c else min(1.0, max(-1.0, c))


@njit(cache=True, inline="always", error_model="numpy")
def _labelling_value(kd: int, cloud: np.ndarray, c0: int, c1: int, c2: int, c3: int) -> float:
    """Weak classifier of kind kd (1-9) on candidates c0..c3 (NaN when one is hidden, -1), with the
    operations of ``geometry.feature_values``; angles stay clipped cosines (see
    :func:`labelling_feature_values`)."""
    if c0 < 0 or c1 < 0 or c2 < 0 or c3 < 0:
        return np.nan
    ax, ay, az = cloud[c0, 0], cloud[c0, 1], cloud[c0, 2]
    ux, uy, uz = cloud[c1, 0] - ax, cloud[c1, 1] - ay, cloud[c1, 2] - az
    if kd == 2:
        return _np_norm3(ux, uy, uz)
    if kd == 4:
        return az - cloud[c1, 2]
    if kd == 7:
        return _np_clip1(uz / _np_norm3(ux, uy, uz))
    if kd == 3 or kd == 6:
        wx = cloud[c3, 0] - cloud[c2, 0]
        wy = cloud[c3, 1] - cloud[c2, 1]
        wz = cloud[c3, 2] - cloud[c2, 2]
        if kd == 3:
            ab = _np_norm3(ux, uy, uz)
            cd = _np_norm3(wx, wy, wz)
            return 2.0 * (ab - cd) / (ab + cd)
        return _np_clip1(_np_dot3(ux, uy, uz, wx, wy, wz) / (_np_norm3(ux, uy, uz) * _np_norm3(wx, wy, wz)))
    vx, vy, vz = cloud[c2, 0] - ax, cloud[c2, 1] - ay, cloud[c2, 2] - az
    if kd == 1:
        return _np_clip1(_np_dot3(ux, uy, uz, vx, vy, vz) / (_np_norm3(ux, uy, uz) * _np_norm3(vx, vy, vz)))
    if kd == 5:
        den = _np_norm3(vx, vy, vz)
        return _np_norm3(ux, uy, uz) / den if den > 0 else np.nan
    cz = ux * vy - uy * vx
    return cz if kd == 9 else 0.5 * _np_norm3(uy * vz - uz * vy, uz * vx - ux * vz, cz)


@njit(cache=True, error_model="numpy")
def labelling_feature_values(points: np.ndarray, offsets: np.ndarray, sols: np.ndarray, nsol: np.ndarray,
                             frames: np.ndarray, order: np.ndarray, kinds: np.ndarray, idx: np.ndarray,
                             n_points: np.ndarray, angle_cols: np.ndarray, out: np.ndarray,
                             angles: np.ndarray) -> None:
    """out[r, j]: weak classifier j (original kinds 1-9) on maximal labelling r, rows frame by frame over
    ``frames`` (all nsol[f] labellings of each); NaN where it reads a hidden marker. The same float64
    value ``geometry.feature_values`` gives (same operations in the same order), except for the angles
    (g1, g6, g7, columns ``angle_cols``): their clipped cosine goes to angles[r, a] for numpy's arccos,
    since numpy's (SIMD) and libm's differ in the last bit. With :func:`typicality_rows` this reproduces
    :func:`mocaplabel.occluded.typicality` bit for bit. A frame's labellings differ in a few markers: a
    classifier reading none of them is evaluated once and copied to every row of the frame."""
    n_cand = idx.max() + 1 if idx.size else 1
    cands = np.full((max(1, sols.shape[1]), n_cand), -1, dtype=np.int64)  # per labelling, per marker
    small = n_cand <= 64
    reads = np.full(kinds.shape[0], _ALL, dtype=np.uint64)  # markers each classifier reads
    for j in range(kinds.shape[0] if small else 0):
        reads[j] = 0
        for t in range(n_points[kinds[j]]):
            reads[j] |= _bit(idx[j, t])
    r = 0
    for q in range(frames.shape[0]):
        f = frames[q]
        k = nsol[f]
        cloud = points[offsets[f] : offsets[f + 1]]
        for s in range(k):
            for p in range(order.shape[0]):
                if order[p] < n_cand:
                    cands[s, order[p]] = sols[f, s, p]
        differ = np.uint64(0)  # markers the frame's labellings do not all agree on
        for s in range(1, k):
            for y in range(n_cand if small else 0):
                if cands[s, y] != cands[0, y]:
                    differ |= _bit(y)
        for j in range(kinds.shape[0]):
            kd = kinds[j]
            i0 = idx[j, 0]
            i1 = idx[j, 1]
            i2 = idx[j, 2] if n_points[kd] > 2 else i0
            i3 = idx[j, 3] if n_points[kd] > 3 else i0
            if small and not reads[j] & differ:
                v = _labelling_value(kd, cloud, cands[0, i0], cands[0, i1], cands[0, i2], cands[0, i3])
                for s in range(k):
                    out[r + s, j] = v
            else:
                for s in range(k):
                    out[r + s, j] = _labelling_value(kd, cloud, cands[s, i0], cands[s, i1], cands[s, i2],
                                                     cands[s, i3])
        for s in range(k):
            for a in range(angle_cols.shape[0]):
                angles[r + s, a] = out[r + s, angle_cols[a]]
        r += k


@njit(cache=True, inline="always")
def _np_block_sum(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise-summation leaf (n <= 128): eight running sums, then the remainder."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def _np_pairwise_sum(a: np.ndarray, n: int, stack: np.ndarray, partial: np.ndarray) -> float:
    """sum(a[:n]) as numpy's pairwise summation adds a contiguous row (leaves of <= 128, halves rounded
    to multiples of 8 beyond), so a row mean here is numpy's to the last bit. The recursion is unrolled
    onto ``stack`` (rows lo, n, combine?) and ``partial``: numba's cache mishandles recursive functions."""
    top = 0
    depth = 0
    stack[0, 0] = 0
    stack[0, 1] = n
    stack[0, 2] = 0
    while top >= 0:
        lo = stack[top, 0]
        k = stack[top, 1]
        combine = stack[top, 2]
        top -= 1
        if combine:
            depth -= 1
            partial[depth - 1] = partial[depth - 1] + partial[depth]
        elif k <= 128:
            partial[depth] = _np_block_sum(a, lo, k)
            depth += 1
        else:
            k2 = k // 2
            k2 -= k2 % 8
            stack[top + 1, 0] = lo
            stack[top + 1, 1] = k
            stack[top + 1, 2] = 1
            stack[top + 2, 0] = lo + k2
            stack[top + 2, 1] = k - k2
            stack[top + 2, 2] = 0
            stack[top + 3, 0] = lo
            stack[top + 3, 1] = k2
            stack[top + 3, 2] = 0
            top += 3
    return partial[0]


@njit(cache=True, error_model="numpy")
def typicality_rows(values: np.ndarray, angles: np.ndarray, angle_cols: np.ndarray, mean: np.ndarray,
                    std: np.ndarray, out: np.ndarray) -> None:
    """out[r] = nanmean(((float32(values[r]) - mean) / std) ** 2) as ``occluded.typicality`` computes it
    from ``evaluate_pool``'s float32 values; angles[r, a] (already through arccos) fill the columns
    ``angle_cols``. A row with nothing evaluated is NaN."""
    p = values.shape[1]
    buf = np.empty(p)
    stack = np.empty((192, 3), dtype=np.int64)  # depth <= log2(p / 64): far below 64 for any row
    partial = np.empty(192)
    for r in range(values.shape[0]):
        for a in range(angle_cols.shape[0]):
            values[r, angle_cols[a]] = angles[r, a]
        cnt = 0
        for j in range(p):
            z = (np.float64(np.float32(values[r, j])) - mean[j]) / std[j]
            z2 = z * z
            if z2 != z2:
                buf[j] = 0.0
            else:
                buf[j] = z2
                cnt += 1
        out[r] = _np_pairwise_sum(buf, p, stack, partial) / cnt


@njit(cache=True)
def decide_occluded_many(sols: np.ndarray, sup: np.ndarray, nsol: np.ndarray, status: np.ndarray,
                         scores: np.ndarray, score_ptr: np.ndarray, ratio: float, min_support: int,
                         trust_truncated: bool, order: np.ndarray, n_model: int
                         ) -> tuple[np.ndarray, np.ndarray]:
    """``occluded.decide_occluded`` on every frame: (assignment (F, n_model), support (F, n_model)).
    scores[score_ptr[f] + k]: typicality of labelling k of frame f (score_ptr[f] < 0: none computed).
    The ratio rule as argsort does it: the lowest score (NaN last) wins when it times 1 + ratio is below
    the runner-up's, so ties and NaN never narrow."""
    n_frames = nsol.shape[0]
    n = order.shape[0]
    assignment = np.full((n_frames, n_model), -1, dtype=np.int64)
    support = np.zeros((n_frames, n_model), dtype=np.int64)
    floor = max(min_support, 0)
    for f in range(n_frames):
        k = nsol[f]
        if k == 0 or (status[f] != 0 and not trust_truncated):
            continue
        r0 = 0
        r1 = k
        if ratio > 0 and k > 1 and score_ptr[f] >= 0:
            base = score_ptr[f]
            i0 = -1
            for r in range(k):
                v = scores[base + r]
                if v == v and (i0 < 0 or v < scores[base + i0]):
                    i0 = r
            i1 = -1
            for r in range(k):
                v = scores[base + r]
                if r != i0 and v == v and (i1 < 0 or v < scores[base + i1]):
                    i1 = r
            if i0 >= 0 and i1 >= 0 and scores[base + i0] * (1.0 + ratio) < scores[base + i1]:
                r0 = i0
                r1 = i0 + 1
        for p in range(n):
            c = sols[f, r0, p]
            least = sup[f, r0, p]
            agree = c >= 0
            for r in range(r0 + 1, r1):
                if sols[f, r, p] != c:
                    agree = False
                least = min(least, sup[f, r, p])
            if agree and least >= floor:
                assignment[f, order[p]] = c
                support[f, order[p]] = least
    return assignment, support


@njit(cache=True)
def labelling_values(cloud: np.ndarray, assignment: np.ndarray, kinds: np.ndarray, idx: np.ndarray,
                     n_points: np.ndarray, out: np.ndarray) -> None:
    """out (P,): each weak classifier's feature on one labelling (``assignment`` (n_model,) candidate
    per model marker, -1 none) of a canonical cloud, NaN where a marker it reads is unassigned; the
    same g_k as ``pool.evaluate_pool`` (angles in radians), one labelling at a time."""
    for j in range(kinds.shape[0]):
        k = kinds[j]
        c0 = c1 = c2 = c3 = 0
        ok = True
        for s in range(n_points[k]):
            a = assignment[idx[j, s]]
            if a < 0:
                ok = False
                break
            if s == 0:
                c0 = a
            elif s == 1:
                c1 = a
            elif s == 2:
                c2 = a
            else:
                c3 = a
        out[j] = feature_value(k, cloud, c0, c1, c2, c3) if ok else np.nan


@njit(cache=True)
def factor_deviations(values: np.ndarray, use: np.ndarray, mean: np.ndarray, std: np.ndarray,
                      loadings: np.ndarray, uniqueness: np.ndarray, reads: np.ndarray, on: np.ndarray,
                      out: np.ndarray) -> None:
    """``verify.marker_deviations`` for one labelling: out (n_model,) for every marker with ``on``, the
    Mahalanobis distance of the features reading it (finite and ``use``) from their Gaussian factor
    model conditioned on the other evaluated features, as a Wilson-Hilferty normal deviate (NaN: no
    feature reads it). Accumulates the rank-r sums per marker instead of slicing matrices."""
    p, r = loadings.shape
    ev = np.empty(p, dtype=np.int64)
    n_ev = 0
    for j in range(p):
        if use[j] and abs(values[j]) < np.inf:  # finite only (NaN: not evaluated)
            ev[n_ev] = j
            n_ev += 1
    z = np.empty(n_ev)
    gram = np.zeros((r, r))
    proj = np.zeros(r)
    for t in range(n_ev):
        j = ev[t]
        z[t] = (values[j] - mean[j]) / std[j]
        for a in range(r):
            wpa = loadings[j, a] / uniqueness[j]
            proj[a] += wpa * z[t]
            for b in range(r):
                gram[a, b] += loadings[j, b] * wpa
    part = np.empty((r, r))
    rhs = np.empty(r)
    for m in range(reads.shape[0]):
        out[m] = np.nan
        if not on[m]:
            continue
        k = 0
        part[:, :] = 0.0
        rhs[:] = 0.0
        for t in range(n_ev):
            j = ev[t]
            if not reads[m, j]:
                continue
            k += 1
            for a in range(r):
                wpa = loadings[j, a] / uniqueness[j]
                rhs[a] += wpa * z[t]
                for b in range(r):
                    part[a, b] += loadings[j, b] * wpa
        if k == 0:
            continue
        s_inv = np.eye(r) + gram - part  # the factors' posterior precision given the other features
        x = np.linalg.solve(s_inv, proj - rhs)
        u = np.zeros(r)
        d2 = 0.0
        for t in range(n_ev):
            j = ev[t]
            if not reads[m, j]:
                continue
            mu = 0.0
            for a in range(r):
                mu += loadings[j, a] * x[a]
            e = z[t] - mu
            d2 += e * e / uniqueness[j]
            for a in range(r):
                u[a] += loadings[j, a] / uniqueness[j] * e
        d2 -= np.dot(u, np.linalg.solve(s_inv + part, u))  # Woodbury
        aa = 2.0 / (9.0 * k)
        out[m] = ((max(d2, 0.0) / k) ** (1.0 / 3.0) - (1.0 - aa)) / np.sqrt(aa)
