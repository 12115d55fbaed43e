"""Compiled inner loops of massive composition (Algorithm 3.1) and clustering/merging (Algorithm 3.2).

Everything here works on undistorted normalised coordinates (undistortion happens once per camera for
the whole trial, in ``_reconstruct``), world mm and pixel tolerances converted with each camera's focal
length. Per frame:

1. composition: for every camera pair <a, b> and every blob pair <i, j>, the distance of blob j to the
   epipolar line of blob i (essential matrix) prunes the pair before any triangulation; survivors are
   triangulated by two-view linear least squares (DLT) and kept when in front of both cameras and their
   RMS reprojection residual is below ``max_residual_px`` (the thesis keeps a raw point when its synthesis
   residue is below the calibration's sensitivity). Each raw point carries its sensitivity S (§3.3), the
   one-factor-at-a-time spread of the 3D point when each of its 4 image coordinates moves by
   ``delta_px``; we evaluate the OAT central difference with the linearised solver, which equals it for
   a step this small (tests check it against the literal OAT of ``sensitivity``).
2. clustering: raw points, best residual first, join the nearest cluster closer than
   ``merge_factor * S`` (clamped to [min_merge_mm, max_merge_mm]) unless that would give the cluster two
   different blobs of the same camera (the thesis' rule 2); otherwise they seed a cluster. Clusters
   are found through a spatial hash of cell max_merge_mm, so the step is linear in the raw points.
3. merging: each cluster is refined by Gauss-Newton over all its cameras; a camera whose reprojection
   error exceeds ``max_residual_px`` is dropped (then re-refined) while more than 2 remain.
4. ghosts: clusters are taken by camera count then residual; with ``exclusive`` a cluster needs at least
   two blobs no better cluster already explains, because one centroid images one marker. This removes
   the two-camera coincidences of Figure 3.10 that geometry alone cannot rule out, and duplicates.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _inv3(M: np.ndarray, out: np.ndarray) -> bool:
    a, b, c = M[0, 0], M[0, 1], M[0, 2]
    d, e, f = M[1, 0], M[1, 1], M[1, 2]
    g, h, i = M[2, 0], M[2, 1], M[2, 2]
    A = e * i - f * h
    B = -(d * i - f * g)
    Cc = d * h - e * g
    det = a * A + b * B + c * Cc
    if abs(det) < 1e-300:
        return False
    inv = 1.0 / det
    out[0, 0] = A * inv
    out[0, 1] = -(b * i - c * h) * inv
    out[0, 2] = (b * f - c * e) * inv
    out[1, 0] = B * inv
    out[1, 1] = (a * i - c * g) * inv
    out[1, 2] = -(a * f - c * d) * inv
    out[2, 0] = Cc * inv
    out[2, 1] = -(a * h - b * g) * inv
    out[2, 2] = (a * e - b * d) * inv
    return True


@njit(cache=True)
def _gauss_newton(X, cams, us, vs, n, Rs, ts, fs, iters, H, Hinv, g):
    """Refine X in place over n observations (cams[k], us[k], vs[k]); returns False if singular."""
    for _ in range(iters):
        for r in range(3):
            g[r] = 0.0
            for s in range(3):
                H[r, s] = 0.0
        for k in range(n):
            c = cams[k]
            R = Rs[c]
            t = ts[c]
            x = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + t[0]
            y = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + t[1]
            z = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + t[2]
            if z < 1e-6:
                return False
            iz = 1.0 / z
            px = x * iz
            py = y * iz
            rx = px - us[k]
            ry = py - vs[k]
            w = fs[c] * fs[c]
            jx0 = (R[0, 0] - px * R[2, 0]) * iz
            jx1 = (R[0, 1] - px * R[2, 1]) * iz
            jx2 = (R[0, 2] - px * R[2, 2]) * iz
            jy0 = (R[1, 0] - py * R[2, 0]) * iz
            jy1 = (R[1, 1] - py * R[2, 1]) * iz
            jy2 = (R[1, 2] - py * R[2, 2]) * iz
            H[0, 0] += w * (jx0 * jx0 + jy0 * jy0)
            H[0, 1] += w * (jx0 * jx1 + jy0 * jy1)
            H[0, 2] += w * (jx0 * jx2 + jy0 * jy2)
            H[1, 1] += w * (jx1 * jx1 + jy1 * jy1)
            H[1, 2] += w * (jx1 * jx2 + jy1 * jy2)
            H[2, 2] += w * (jx2 * jx2 + jy2 * jy2)
            g[0] += w * (jx0 * rx + jy0 * ry)
            g[1] += w * (jx1 * rx + jy1 * ry)
            g[2] += w * (jx2 * rx + jy2 * ry)
        H[1, 0] = H[0, 1]
        H[2, 0] = H[0, 2]
        H[2, 1] = H[1, 2]
        if not _inv3(H, Hinv):
            return False
        for r in range(3):
            X[r] -= Hinv[r, 0] * g[0] + Hinv[r, 1] * g[1] + Hinv[r, 2] * g[2]
    return True


@njit(cache=True, inline="always")
def _reproj_px(X, c, u, v, Rs, ts, fs):
    R = Rs[c]
    t = ts[c]
    x = R[0, 0] * X[0] + R[0, 1] * X[1] + R[0, 2] * X[2] + t[0]
    y = R[1, 0] * X[0] + R[1, 1] * X[1] + R[1, 2] * X[2] + t[1]
    z = R[2, 0] * X[0] + R[2, 1] * X[1] + R[2, 2] * X[2] + t[2]
    if z <= 0:
        return 1e30
    dx = x / z - u
    dy = y / z - v
    return np.sqrt(dx * dx + dy * dy) * fs[c]


@njit(cache=True)
def compose_frame(xn, off, C, Rs, ts, fs, Es, pairs, epi_px, max_res_px, delta_px, min_depth,
                  rawX, rawRes, rawS, rawCam, rawBlob):
    """Algorithm 3.1 on one frame. ``off`` (C + 1,) blob ranges of this frame in ``xn``.
    Fills the raw buffers (capacity must be >= sum over pairs of na * nb); returns the raw point count."""
    nraw = 0
    M = np.empty((3, 3))
    Minv = np.empty((3, 3))
    A = np.empty((4, 3))
    bvec = np.empty(4)
    dep = np.empty(4)
    for p in range(pairs.shape[0]):
        a = pairs[p, 0]
        b = pairs[p, 1]
        sa = off[a]
        na = off[a + 1] - sa
        sb = off[b]
        nb = off[b + 1] - sb
        if na == 0 or nb == 0:
            continue
        E = Es[a, b]
        Ra = Rs[a]
        Rb = Rs[b]
        ta = ts[a]
        tb = ts[b]
        for i in range(na):
            ua = xn[sa + i, 0]
            va = xn[sa + i, 1]
            l0 = E[0, 0] * ua + E[0, 1] * va + E[0, 2]
            l1 = E[1, 0] * ua + E[1, 1] * va + E[1, 2]
            l2 = E[2, 0] * ua + E[2, 1] * va + E[2, 2]
            nl = np.sqrt(l0 * l0 + l1 * l1)
            if nl < 1e-300:
                continue
            scale = fs[b] / nl
            for r in range(3):
                A[0, r] = ua * Ra[2, r] - Ra[0, r]
                A[1, r] = va * Ra[2, r] - Ra[1, r]
            bvec[0] = ta[0] - ua * ta[2]
            bvec[1] = ta[1] - va * ta[2]
            for j in range(nb):
                ub = xn[sb + j, 0]
                vb = xn[sb + j, 1]
                if abs(l0 * ub + l1 * vb + l2) * scale > epi_px:
                    continue
                for r in range(3):
                    A[2, r] = ub * Rb[2, r] - Rb[0, r]
                    A[3, r] = vb * Rb[2, r] - Rb[1, r]
                bvec[2] = tb[0] - ub * tb[2]
                bvec[3] = tb[1] - vb * tb[2]
                for r in range(3):
                    for s in range(r, 3):
                        acc = 0.0
                        for k in range(4):
                            acc += A[k, r] * A[k, s]
                        M[r, s] = acc
                        M[s, r] = acc
                if not _inv3(M, Minv):
                    continue
                rx0 = 0.0
                rx1 = 0.0
                rx2 = 0.0
                for k in range(4):
                    rx0 += A[k, 0] * bvec[k]
                    rx1 += A[k, 1] * bvec[k]
                    rx2 += A[k, 2] * bvec[k]
                X0 = Minv[0, 0] * rx0 + Minv[0, 1] * rx1 + Minv[0, 2] * rx2
                X1 = Minv[1, 0] * rx0 + Minv[1, 1] * rx1 + Minv[1, 2] * rx2
                X2 = Minv[2, 0] * rx0 + Minv[2, 1] * rx1 + Minv[2, 2] * rx2
                za = Ra[2, 0] * X0 + Ra[2, 1] * X1 + Ra[2, 2] * X2 + ta[2]
                zb = Rb[2, 0] * X0 + Rb[2, 1] * X1 + Rb[2, 2] * X2 + tb[2]
                if za < min_depth or zb < min_depth:
                    continue
                xa = (Ra[0, 0] * X0 + Ra[0, 1] * X1 + Ra[0, 2] * X2 + ta[0]) / za - ua
                ya = (Ra[1, 0] * X0 + Ra[1, 1] * X1 + Ra[1, 2] * X2 + ta[1]) / za - va
                xb = (Rb[0, 0] * X0 + Rb[0, 1] * X1 + Rb[0, 2] * X2 + tb[0]) / zb - ub
                yb = (Rb[1, 0] * X0 + Rb[1, 1] * X1 + Rb[1, 2] * X2 + tb[1]) / zb - vb
                ea = (xa * xa + ya * ya) * fs[a] * fs[a]
                eb = (xb * xb + yb * yb) * fs[b] * fs[b]
                res = np.sqrt(0.5 * (ea + eb))
                if res > max_res_px:
                    continue
                # OAT sensitivity, linearised: dX/dcoord_k = Minv A_k^T * depth_k (see module docstring).
                dep[0] = za
                dep[1] = za
                dep[2] = zb
                dep[3] = zb
                S = 0.0
                for k in range(4):
                    step = 2.0 * delta_px / (fs[a] if k < 2 else fs[b]) * dep[k]
                    for r in range(3):
                        S += abs(Minv[r, 0] * A[k, 0] + Minv[r, 1] * A[k, 1] + Minv[r, 2] * A[k, 2]) * step
                rawX[nraw, 0] = X0
                rawX[nraw, 1] = X1
                rawX[nraw, 2] = X2
                rawRes[nraw] = res
                rawS[nraw] = S / 12.0
                rawCam[nraw, 0] = a
                rawCam[nraw, 1] = b
                rawBlob[nraw, 0] = i
                rawBlob[nraw, 1] = j
                nraw += 1
    return nraw


@njit(cache=True)
def merge_frame(xn, off, C, Rs, ts, fs, nraw, rawX, rawRes, rawS, rawCam, rawBlob, merge_factor,
                min_merge, max_merge, max_res_px, min_cameras, iters, exclusive, max_out,
                outX, outRes, outN, outS, outBlob):
    """Algorithm 3.2 plus refinement and ghost rule on one frame; writes up to ``max_out`` points to the
    output buffers (best first) and returns their count."""
    order = np.argsort(rawRes[:nraw])
    cSum = np.zeros((nraw, 3))
    cCtr = np.zeros((nraw, 3))
    cN = np.zeros(nraw)
    cS = np.zeros(nraw)
    cBlob = np.full((nraw, C), -1, dtype=np.int64)
    # Spatial hash of clusters by the cell (size max_merge) of their seed: a raw point only visits the
    # clusters of its 27 neighbouring cells instead of all of them (ghost-heavy frames have thousands).
    size = 64
    while size < 4 * nraw:
        size *= 2
    mask = size - 1
    head = np.full(size, -1, dtype=np.int64)
    nxt = np.full(max(nraw, 1), -1, dtype=np.int64)
    inv_cell = 1.0 / max_merge
    ncl = 0
    for q in order:
        a = rawCam[q, 0]
        b = rawCam[q, 1]
        i = rawBlob[q, 0]
        j = rawBlob[q, 1]
        qx = int(np.floor(rawX[q, 0] * inv_cell))
        qy = int(np.floor(rawX[q, 1] * inv_cell))
        qz = int(np.floor(rawX[q, 2] * inv_cell))
        best = -1
        bestd = 1e300
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                for oz in range(-1, 2):
                    h = ((qx + ox) * 73856093) ^ ((qy + oy) * 19349663) ^ ((qz + oz) * 83492791)
                    k = head[h & mask]
                    while k >= 0:
                        dx = rawX[q, 0] - cCtr[k, 0]
                        dy = rawX[q, 1] - cCtr[k, 1]
                        dz = rawX[q, 2] - cCtr[k, 2]
                        d = np.sqrt(dx * dx + dy * dy + dz * dz)
                        tol = merge_factor * max(rawS[q], cS[k] / cN[k])
                        tol = min(max(tol, min_merge), max_merge)
                        if d < tol and d < bestd:
                            ba = cBlob[k, a]
                            bb = cBlob[k, b]
                            if (ba == -1 or ba == i) and (bb == -1 or bb == j):
                                best = k
                                bestd = d
                        k = nxt[k]
        if best < 0:
            best = ncl
            ncl += 1
            h = (qx * 73856093) ^ (qy * 19349663) ^ (qz * 83492791)
            nxt[best] = head[h & mask]
            head[h & mask] = best
        for r in range(3):
            cSum[best, r] += rawX[q, r]
        cN[best] += 1.0
        cS[best] += rawS[q]
        for r in range(3):
            cCtr[best, r] = cSum[best, r] / cN[best]
        cBlob[best, a] = i
        cBlob[best, b] = j

    # Refine every cluster over all its cameras.
    fX = np.empty((ncl, 3))
    fRes = np.full(ncl, 1e30)
    fN = np.zeros(ncl, dtype=np.int64)
    cams = np.empty(C, dtype=np.int64)
    us = np.empty(C)
    vs = np.empty(C)
    err = np.empty(C)
    X = np.empty(3)
    H = np.empty((3, 3))
    Hinv = np.empty((3, 3))
    g = np.empty(3)
    for k in range(ncl):
        n = 0
        for c in range(C):
            if cBlob[k, c] >= 0:
                cams[n] = c
                us[n] = xn[off[c] + cBlob[k, c], 0]
                vs[n] = xn[off[c] + cBlob[k, c], 1]
                n += 1
        for r in range(3):
            X[r] = cCtr[k, r]
        worst = 0
        sq = 0.0
        while True:
            if not _gauss_newton(X, cams, us, vs, n, Rs, ts, fs, iters, H, Hinv, g):
                n = 0
                break
            worst = 0
            sq = 0.0
            for m in range(n):
                err[m] = _reproj_px(X, cams[m], us[m], vs[m], Rs, ts, fs)
                sq += err[m] * err[m]
                if err[m] > err[worst]:
                    worst = m
            if err[worst] <= max_res_px or n <= 2:
                break
            # Drop the camera that disagrees most (a ghost blob that slipped into the cluster).
            cBlob[k, cams[worst]] = -1
            n -= 1
            cams[worst] = cams[n]
            us[worst] = us[n]
            vs[worst] = vs[n]
        if n < 2:
            continue
        rms = np.sqrt(sq / n)
        if rms > max_res_px or err[worst] > max_res_px:
            continue
        fN[k] = n
        fRes[k] = rms
        for r in range(3):
            fX[k, r] = X[r]

    # Best first: more cameras, then smaller residual; claim blobs (ghost rule).
    key = np.empty(ncl)
    for k in range(ncl):
        key[k] = -fN[k] * 1e6 + min(fRes[k], 1e5)
    rank = np.argsort(key)
    claimed = np.zeros(off[C] - off[0], dtype=np.bool_)
    nout = 0
    for k in rank:
        if fN[k] < max(min_cameras, 2):
            continue
        if nout >= max_out:
            break
        if exclusive:
            free = 0
            for c in range(C):
                if cBlob[k, c] >= 0 and not claimed[off[c] - off[0] + cBlob[k, c]]:
                    free += 1
            if free < 2:
                continue
        for c in range(C):
            if cBlob[k, c] >= 0:
                claimed[off[c] - off[0] + cBlob[k, c]] = True
            outBlob[nout, c] = cBlob[k, c]
        for r in range(3):
            outX[nout, r] = fX[k, r]
        outRes[nout] = fRes[k]
        outN[nout] = fN[k]
        outS[nout] = cS[k] / cN[k]
        nout += 1
    return nout


@njit(cache=True)
def reconstruct_trial(xn, offsets, T, C, Rs, ts, fs, Es, pairs, epi_px, max_res_px, delta_px, min_depth,
                      merge_factor, min_merge, max_merge, min_cameras, iters, exclusive, max_out):
    """Composition and merging of every frame. ``offsets`` (T * C + 1,). Returns flat per-point arrays and
    (T + 1,) frame starts, plus the raw point count of each frame."""
    cap = 64
    outX = np.empty((cap, 3))
    outRes = np.empty(cap)
    outN = np.empty(cap, dtype=np.int64)
    outS = np.empty(cap)
    outBlob = np.empty((cap, C), dtype=np.int64)
    starts = np.zeros(T + 1, dtype=np.int64)
    nraw_frames = np.zeros(T, dtype=np.int64)
    rawcap = 16
    rawX = np.empty((rawcap, 3))
    rawRes = np.empty(rawcap)
    rawS = np.empty(rawcap)
    rawCam = np.empty((rawcap, 2), dtype=np.int64)
    rawBlob = np.empty((rawcap, 2), dtype=np.int64)
    fX = np.empty((max_out, 3))
    fRes = np.empty(max_out)
    fN = np.empty(max_out, dtype=np.int64)
    fS = np.empty(max_out)
    fBlob = np.empty((max_out, C), dtype=np.int64)
    total = 0
    for t in range(T):
        off = offsets[t * C: t * C + C + 1]
        need = 0
        for p in range(pairs.shape[0]):
            need += (off[pairs[p, 0] + 1] - off[pairs[p, 0]]) * (off[pairs[p, 1] + 1] - off[pairs[p, 1]])
        if need > rawcap:
            rawcap = max(need, 2 * rawcap)
            rawX = np.empty((rawcap, 3))
            rawRes = np.empty(rawcap)
            rawS = np.empty(rawcap)
            rawCam = np.empty((rawcap, 2), dtype=np.int64)
            rawBlob = np.empty((rawcap, 2), dtype=np.int64)
        nraw = compose_frame(xn, off, C, Rs, ts, fs, Es, pairs, epi_px, max_res_px, delta_px, min_depth,
                             rawX, rawRes, rawS, rawCam, rawBlob)
        nraw_frames[t] = nraw
        n = merge_frame(xn, off, C, Rs, ts, fs, nraw, rawX, rawRes, rawS, rawCam, rawBlob, merge_factor,
                        min_merge, max_merge, max_res_px, min_cameras, iters, exclusive, max_out,
                        fX, fRes, fN, fS, fBlob)
        if total + n > cap:
            newcap = max(2 * cap, total + n)
            tmpX = np.empty((newcap, 3))
            tmpX[:total] = outX[:total]
            outX = tmpX
            tmpR = np.empty(newcap)
            tmpR[:total] = outRes[:total]
            outRes = tmpR
            tmpN = np.empty(newcap, dtype=np.int64)
            tmpN[:total] = outN[:total]
            outN = tmpN
            tmpS = np.empty(newcap)
            tmpS[:total] = outS[:total]
            outS = tmpS
            tmpB = np.empty((newcap, C), dtype=np.int64)
            tmpB[:total] = outBlob[:total]
            outBlob = tmpB
            cap = newcap
        outX[total: total + n] = fX[:n]
        outRes[total: total + n] = fRes[:n]
        outN[total: total + n] = fN[:n]
        outS[total: total + n] = fS[:n]
        outBlob[total: total + n] = fBlob[:n]
        total += n
        starts[t + 1] = total
    return outX[:total], outRes[:total], outN[:total], outS[:total], outBlob[:total], starts, nraw_frames
