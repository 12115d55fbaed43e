"""Vectorised multi-view triangulation on undistorted normalised coordinates (numpy, many points at once).

Shapes: ``xn`` (C, n, 2) normalised image coordinates, ``seen`` (C, n) bool, ``Rs`` (C, 3, 3), ``ts`` (C, 3)
mm, ``fs`` (C,) focal px. Residuals are weighted by the focal length so that they are in pixels.
"""

from __future__ import annotations

import numpy as np


def triangulate_linear(xn: np.ndarray, seen: np.ndarray, Rs: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """(n, 3) linear (DLT, inhomogeneous) least-squares points; rows with < 2 cameras are garbage."""
    w = seen.astype(np.float64)[..., None]  # (C, n, 1)
    # Rows u*P3 - P1 and v*P3 - P2 of the DLT system, with P = [R | t].
    A1 = xn[..., 0:1] * Rs[:, None, 2, :] - Rs[:, None, 0, :]  # (C, n, 3)
    A2 = xn[..., 1:2] * Rs[:, None, 2, :] - Rs[:, None, 1, :]
    b1 = -(xn[..., 0] * ts[:, None, 2] - ts[:, None, 0])  # (C, n)
    b2 = -(xn[..., 1] * ts[:, None, 2] - ts[:, None, 1])
    A1, A2 = A1 * w, A2 * w
    M = np.einsum("cni,cnj->nij", A1, A1) + np.einsum("cni,cnj->nij", A2, A2)
    r = np.einsum("cni,cn->ni", A1, b1) + np.einsum("cni,cn->ni", A2, b2)
    M = M + np.eye(3) * 1e-12  # keeps singular rows (unseen points) solvable; they are masked later
    return np.linalg.solve(M, r[..., None])[..., 0]


def refine_points(
    X: np.ndarray,
    xn: np.ndarray,
    seen: np.ndarray,
    Rs: np.ndarray,
    ts: np.ndarray,
    fs: np.ndarray,
    iterations: int = 3,
) -> np.ndarray:
    """Gauss-Newton on the pixel reprojection error of every point over the cameras that saw it."""
    X = np.array(X, dtype=np.float64, copy=True)
    w = (seen * fs[:, None] ** 2).astype(np.float64)  # (C, n)
    for _ in range(iterations):
        cam = np.einsum("cij,nj->cni", Rs, X) + ts[:, None, :]  # (C, n, 3)
        z = cam[..., 2]
        z = np.where(np.abs(z) < 1e-9, 1e-9, z)
        px = cam[..., 0] / z
        py = cam[..., 1] / z
        rx = px - xn[..., 0]
        ry = py - xn[..., 1]
        # d(px, py)/dX = (1/z) [[1, 0, -px], [0, 1, -py]] R
        jx = (Rs[:, None, 0, :] - px[..., None] * Rs[:, None, 2, :]) / z[..., None]
        jy = (Rs[:, None, 1, :] - py[..., None] * Rs[:, None, 2, :]) / z[..., None]
        H = np.einsum("cn,cni,cnj->nij", w, jx, jx) + np.einsum("cn,cni,cnj->nij", w, jy, jy)
        g = np.einsum("cn,cni,cn->ni", w, jx, rx) + np.einsum("cn,cni,cn->ni", w, jy, ry)
        H = H + np.eye(3) * 1e-9
        X = X - np.linalg.solve(H, g[..., None])[..., 0]
    return X
