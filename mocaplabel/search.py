"""Tree search for every labelling a strong classifier accepts (thesis §4.4.2), compiled with numba.

Markers are assigned in a fixed order; each weak classifier is checked at the level where its last
marker gets assigned, and the first one that fails prunes the whole branch. Candidates may outnumber
markers (ghosts, other body markers): any candidate may go to any marker, each at most once.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import feature_value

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
