"""The calibrated camera and the camera group (aniposelib vocabulary), frozen and validated.

Conventions (thesis §3.3, eq. 3.1-3.5, which is the OpenCV model):
- world points are float64 millimetres; image points are pixels, origin at the top-left pixel centre;
- ``R``, ``t`` map world to camera: ``X_cam = R @ X_world + t`` (so the camera centre is ``-R.T @ t``);
- ``K`` is the 3x3 intrinsic matrix, ``dist`` the OpenCV coefficients ``k1 k2 p1 p2 [k3 [k4 k5 k6 ...]]``
  (radial eq. 3.3, tangential eq. 3.4);
- ``size`` is (width, height) in pixels.

Undistortion goes through ``cv2.undistortPoints`` with a tight stopping rule (``criteria``): OpenCV's
default five iterations leave tenths of a pixel of error near the image corners under strong
distortion, which would already spend the whole 0.1 mm budget of a noise-free round trip.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from ..errors import CalibrationError

_DIST_LENGTHS = (0, 4, 5, 8, 12, 14)  # the coefficient counts OpenCV accepts
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)


def _array(cam: str, fld: str, value: object, shape: tuple[int, ...] | None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"camera {cam!r}: {fld} must be numbers, got {value!r}") from None
    if shape is not None:
        if arr.size == int(np.prod(shape)) and arr.ndim != len(shape) and arr.squeeze().ndim <= 1:
            arr = arr.reshape(shape)  # accept a 3x1 / 1x3 column or row for a vector
        if arr.shape != shape:
            raise CalibrationError(f"camera {cam!r}: {fld} must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise CalibrationError(f"camera {cam!r}: {fld} contains NaN or infinity")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera. Fields are validated and stored as read-only float64 arrays.

    name: unique within a group. size: (width, height) px. K: (3, 3). dist: (0|4|5|8|12|14,) OpenCV
    coefficients. R: (3, 3) proper rotation world->camera. t: (3,) mm.
    """

    name: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        name = self.name
        if not isinstance(name, str) or not name.strip():
            raise CalibrationError(f"camera name must be a non-empty string, got {name!r}")
        try:
            w, h = (int(v) for v in self.size)
            ok = all(float(v) == int(v) for v in self.size) and w > 0 and h > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise CalibrationError(f"camera {name!r}: size must be (width, height) positive pixels, "
                                   f"got {self.size!r}")
        K = _array(name, "K", self.K, (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], (0, 0, 1)) or K[1, 0] != 0:
            raise CalibrationError(f"camera {name!r}: K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] "
                                   f"with fx, fy > 0, got {K.tolist()}")
        dist = _array(name, "dist", self.dist, None).ravel()
        if dist.size not in _DIST_LENGTHS:
            raise CalibrationError(f"camera {name!r}: dist must hold {_DIST_LENGTHS} OpenCV coefficients "
                                   f"(k1 k2 p1 p2 k3 ...), got {dist.size}")
        R = _array(name, "R", self.R, (3, 3))
        err = float(np.abs(R @ R.T - np.eye(3)).max())
        if err > 1e-6 or np.linalg.det(R) < 0:
            raise CalibrationError(f"camera {name!r}: R is not a rotation (|R R^T - I| = {err:.2g}, "
                                   f"det = {np.linalg.det(R):.3f}); store world->camera rotation matrices")
        t = _array(name, "t", self.t, (3,))
        for fld, val in (("size", (w, h)), ("K", K), ("dist", dist), ("R", R), ("t", t)):
            object.__setattr__(self, fld, val)

    # -- derived quantities -------------------------------------------------------------------------

    @cached_property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world mm."""
        return -self.R.T @ self.t

    @cached_property
    def rvec(self) -> np.ndarray:
        """(3,) Rodrigues vector of R (anipose/OpenCV storage)."""
        return cv2.Rodrigues(np.ascontiguousarray(self.R))[0].ravel()

    @cached_property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix K [R | t] for undistorted pixels."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def focal(self) -> float:
        """Mean focal length in px; converts normalised-plane distances to pixels."""
        return 0.5 * float(self.K[0, 0] + self.K[1, 1])

    # -- geometry -----------------------------------------------------------------------------------

    def depth(self, points: np.ndarray) -> np.ndarray:
        """(n,) distance along the optical axis in mm; <= 0 means behind the camera."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return pts @ self.R[2] + self.t[2]

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) world mm -> (n, 2) distorted pixels (eq. 3.5). Points behind the camera still project;
        use ``depth`` or ``in_view`` to reject them."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros((0, 2))
        out, _ = cv2.projectPoints(pts, self.rvec, self.t, self.K, self.dist)
        return out.reshape(-1, 2)

    def in_view(self, points: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """(n,) bool: in front of the camera and inside the image (less ``margin_px``)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        ok = np.isfinite(pts).all(axis=1)
        ok &= np.where(ok, self.depth(np.where(ok[:, None], pts, 0.0)), -1.0) > 0
        uv = np.full((len(pts), 2), np.nan)
        if ok.any():
            uv[ok] = self.project(pts[ok])
            # Far outside the image the polynomial distortion model folds back on itself; require the
            # undistorted direction to be inside a generous cone too.
            cam = pts[ok] @ self.R.T + self.t
            xn = cam[:, :2] / cam[:, 2:3]
            lim = 1.5 * np.array(self.size) / np.array([self.K[0, 0], self.K[1, 1]])
            ok[ok] &= (np.abs(xn) < lim).all(axis=1)
        w, h = self.size
        with np.errstate(invalid="ignore"):
            ok &= (uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= w - 0.5 - margin_px)
            ok &= (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= h - 0.5 - margin_px)
        return ok

    def undistort(self, points2d: np.ndarray, pixels: bool = False) -> np.ndarray:
        """(n, 2) distorted pixels -> (n, 2) undistorted normalised coordinates (x/z, y/z), or undistorted
        pixels (``P=K``) when ``pixels``."""
        pts = np.asarray(points2d, dtype=np.float64).reshape(-1, 1, 2)
        if len(pts) == 0:
            return np.zeros((0, 2))
        P = self.K if pixels else None
        out = cv2.undistortPoints(pts, self.K, self.dist, None, None, P, _UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    def replace(self, **changes: object) -> Camera:
        fields = {f: getattr(self, f) for f in ("name", "size", "K", "dist", "R", "t")}
        fields.update(changes)
        return Camera(**fields)  # type: ignore[arg-type]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


@dataclass(frozen=True, eq=False)
class CameraGroup:
    """An ordered, named set of calibrated cameras sharing one world frame (mm)."""

    cameras: tuple[Camera, ...]
    metadata: dict | None = None

    def __post_init__(self) -> None:
        cams = tuple(self.cameras)
        if len(cams) < 2:
            raise CalibrationError(f"a calibration needs at least 2 cameras, got {len(cams)}")
        for cam in cams:
            if not isinstance(cam, Camera):
                raise CalibrationError(f"cameras must be Camera objects, got {type(cam).__name__}")
        names = [c.name for c in cams]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise CalibrationError(f"camera names must be unique; repeated: {', '.join(dup)}")
        object.__setattr__(self, "cameras", cams)
        object.__setattr__(self, "metadata", dict(self.metadata or {}))

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def __getitem__(self, key: int | str) -> Camera:
        if isinstance(key, str):
            for cam in self.cameras:
                if cam.name == key:
                    return cam
            raise KeyError(f"no camera named {key!r}; cameras are {', '.join(self.names)}")
        return self.cameras[key]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def essential(self, a: int, b: int) -> np.ndarray:
        """(3, 3) E with ``x_b^T E x_a = 0`` for normalised undistorted homogeneous points of cameras a, b."""
        ca, cb = self.cameras[a], self.cameras[b]
        R_ab = cb.R @ ca.R.T
        t_ab = cb.t - R_ab @ ca.t
        return _skew(t_ab) @ R_ab

    def fundamental(self, a: int, b: int) -> np.ndarray:
        """(3, 3) F with ``p_b^T F p_a = 0`` for undistorted pixel points of cameras a, b."""
        ka = np.linalg.inv(self.cameras[a].K)
        kb = np.linalg.inv(self.cameras[b].K)
        return kb.T @ self.essential(a, b) @ ka

    def project(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) world mm -> (C, n, 2) distorted pixels."""
        return np.stack([c.project(points) for c in self.cameras])

    def triangulate(self, points2d: np.ndarray, refine: bool = True) -> np.ndarray:
        """(C, n, 2) distorted pixels (NaN where a camera did not see the point) -> (n, 3) mm.

        Linear least squares over every camera that saw the point, then (``refine``) Gauss-Newton on the
        reprojection error. Points seen by fewer than 2 cameras are NaN."""
        from ._refine import refine_points, triangulate_linear

        p2 = np.asarray(points2d, dtype=np.float64)
        if p2.ndim != 3 or p2.shape[0] != len(self) or p2.shape[2] != 2:
            raise ValueError(f"points2d must be ({len(self)}, n, 2), got {p2.shape}")
        n = p2.shape[1]
        seen = np.isfinite(p2).all(axis=2)
        xn = np.zeros_like(p2)
        for c, cam in enumerate(self.cameras):
            if seen[c].any():
                xn[c, seen[c]] = cam.undistort(p2[c, seen[c]])
        Rs, ts, fs = self.stacked()
        X = triangulate_linear(xn, seen, Rs, ts)
        if refine:
            X = refine_points(X, xn, seen, Rs, ts, fs, iterations=5)
        X[seen.sum(axis=0) < 2] = np.nan
        return X.reshape(n, 3)

    def reprojection_error(self, points3d: np.ndarray, points2d: np.ndarray) -> np.ndarray:
        """(C, n) pixel distance between the projection of (n, 3) points and (C, n, 2) observations."""
        proj = self.project(np.nan_to_num(np.asarray(points3d, dtype=np.float64)))
        err = np.linalg.norm(proj - np.asarray(points2d, dtype=np.float64), axis=2)
        err[~np.isfinite(np.asarray(points3d)).all(axis=1)[None].repeat(len(self), 0)] = np.nan
        return err

    def stacked(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(C, 3, 3) R, (C, 3) t and (C,) focal px as contiguous arrays for the compiled kernels."""
        Rs = np.ascontiguousarray(np.stack([c.R for c in self.cameras]))
        ts = np.ascontiguousarray(np.stack([c.t for c in self.cameras]))
        fs = np.array([c.focal for c in self.cameras])
        return Rs, ts, fs
