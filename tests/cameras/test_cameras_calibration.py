"""Camera model, calibration file formats (JSON, OpenCV YAML, anipose TOML) and their validation."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from mocaplabel.cameras import (
    Camera,
    CameraGroup,
    group_from_dict,
    group_to_dict,
    read_calibration,
    ring_rig,
    write_calibration,
)
from mocaplabel.errors import CalibrationError

# The layout aniposelib's CameraGroup.dump writes (from its test data, values shortened).
ANIPOSE_TOML = """\
[cam_0]
name = "cam088"
size = [ 1440, 1080,]
matrix = [ [ 1852.4, 0.0, 719.5,], [ 0.0, 1852.4, 539.5,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.0361, 0.0, 0.0, 0.0, 0.0,]
rotation = [ -0.0017, -0.0017, -0.0045,]
translation = [ 2.55, -2.77, -18.17,]

[cam_1]
name = "cam091"
size = [ 1440, 1080,]
matrix = [ [ 1935.9, 0.0, 719.5,], [ 0.0, 1935.9, 539.5,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.313, 0.0, 0.0, 0.0, 0.0,]
rotation = [ -0.2256, -2.9820, 0.3874,]
translation = [ 117.36, 262.49, 1478.81,]

[metadata]
adjusted = true
error = 1.668
"""


def _group(n: int = 4) -> CameraGroup:
    return ring_rig(np.array([100.0, -200.0, 900.0]), n_cameras=n, dist=(-0.1, 0.03, 1e-3, -2e-3, 0.004))


def _same(a: CameraGroup, b: CameraGroup, tol: float = 1e-9) -> None:
    assert a.names == b.names
    for ca, cb in zip(a, b, strict=True):
        assert ca.size == cb.size
        for f in ("K", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(ca, f), getattr(cb, f), atol=tol, rtol=0, err_msg=f)


@pytest.mark.parametrize("name", ["cal.json", "cal.yaml", "cal.xml", "calibration.toml"])
def test_round_trip_every_format(tmp_path, name):
    group = _group()
    path = write_calibration(group, tmp_path / name)
    _same(group, read_calibration(path))


def test_anipose_toml_written_by_aniposelib_reads(tmp_path):
    path = tmp_path / "calibration.toml"
    path.write_text(ANIPOSE_TOML)
    group = read_calibration(path)
    assert group.names == ("cam088", "cam091")
    cam = group["cam091"]
    assert cam.size == (1440, 1080)
    np.testing.assert_allclose(cam.R, cv2.Rodrigues(np.array([-0.2256, -2.9820, 0.3874]))[0], atol=1e-12)
    np.testing.assert_allclose(cam.t, [117.36, 262.49, 1478.81])
    np.testing.assert_allclose(cam.rvec, [-0.2256, -2.9820, 0.3874], atol=1e-9)
    assert group.metadata["adjusted"] is True


def test_anipose_order_survives_more_than_ten_cameras(tmp_path):
    # aniposelib loads tables in sorted-name order; zero-padded names keep cam_10 after cam_09.
    group = _group(12)
    path = write_calibration(group, tmp_path / "calibration.toml")
    assert "[cam_00]" in path.read_text() and "[cam_11]" in path.read_text()
    _same(group, read_calibration(path))


def test_json_document_is_the_api_payload():
    group = _group(3)
    doc = json.loads(json.dumps(group_to_dict(group)))
    _same(group, group_from_dict(doc))
    doc["units"] = "m"
    doc["cameras"][0]["t"] = [0.0, 0.0, 2.5]
    np.testing.assert_allclose(group_from_dict(doc)[0].t, [0, 0, 2500.0])


def _cam_doc(**changes):
    cam = _group(2)[0]
    d = {"name": "camA", "size": [800, 800], "K": cam.K.tolist(), "dist": cam.dist.tolist(),
         "R": cam.R.tolist(), "t": cam.t.tolist()}
    d.update(changes)
    return d


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"K": [[500, 0, 400], [0, 500, 400]]}, "K"),
        ({"K": [[-500, 0, 400], [0, 500, 400], [0, 0, 1]]}, "K"),
        ({"R": np.diag([1.0, 1.0, 1.1]).tolist()}, "R"),
        ({"R": np.diag([1.0, 1.0, -1.0]).tolist()}, "R"),
        ({"R": [[1, 0], [0, 1]]}, "R"),
        ({"t": [0.0, float("nan"), 1.0]}, "t"),
        ({"t": [0.0, 1.0]}, "t"),
        ({"dist": [0.1, 0.2, 0.3]}, "dist"),
        ({"dist": [0.1, float("inf"), 0, 0, 0]}, "dist"),
        ({"size": [800, -1]}, "size"),
        ({"K": "eye"}, "K"),
    ],
)
def test_bad_camera_named_with_field(changes, field):
    doc = {"format": "mocaplabel-calibration", "version": 1,
           "cameras": [_cam_doc(**changes), _cam_doc(name="camB")]}
    with pytest.raises(CalibrationError, match=rf"camera 'camA'.*{field}"):
        group_from_dict(doc)


def test_bad_group_and_files(tmp_path):
    with pytest.raises(CalibrationError, match="missing field 'R'"):
        doc = _cam_doc()
        del doc["R"]
        group_from_dict({"format": "mocaplabel-calibration", "version": 1, "cameras": [doc, _cam_doc()]})
    with pytest.raises(CalibrationError, match="unique"):
        group_from_dict({"format": "mocaplabel-calibration", "version": 1,
                         "cameras": [_cam_doc(), _cam_doc()]})
    with pytest.raises(CalibrationError, match="at least 2"):
        group_from_dict({"format": "mocaplabel-calibration", "version": 1, "cameras": [_cam_doc()]})
    (tmp_path / "x.json").write_text("{nope")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        read_calibration(tmp_path / "x.json")
    (tmp_path / "x.toml").write_text(ANIPOSE_TOML.replace("rotation = [ -0.2256, -2.9820, 0.3874,]",
                                                          "rotation = [ 1.0, 2.0 ]"))
    with pytest.raises(CalibrationError, match=r"camera 'cam091'.*rotation"):
        read_calibration(tmp_path / "x.toml")
    with pytest.raises(CalibrationError, match="extension"):
        read_calibration(tmp_path / "x.txt")


def test_project_is_the_thesis_model():
    """Eq. 3.1-3.5 written out by hand agree with the OpenCV projection the camera uses."""
    cam = _group()[0]
    rng = np.random.default_rng(1)
    X = rng.uniform([-500, -700, 100], [700, 500, 1700], (50, 3))
    Xc = X @ cam.R.T + cam.t
    x, y = Xc[:, 0] / Xc[:, 2], Xc[:, 1] / Xc[:, 2]
    k1, k2, p1, p2, k3 = cam.dist
    r2 = x * x + y * y
    radial = k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x + x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y + y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    uv = np.c_[cam.K[0, 0] * xd + cam.K[0, 2], cam.K[1, 1] * yd + cam.K[1, 2]]
    np.testing.assert_allclose(cam.project(X), uv, atol=1e-9)
    np.testing.assert_allclose(cam.undistort(uv), np.c_[x, y], atol=1e-10)
    np.testing.assert_allclose(cam.undistort(uv, pixels=True),
                               np.c_[x * cam.K[0, 0] + cam.K[0, 2], y * cam.K[1, 1] + cam.K[1, 2]], atol=1e-6)


def test_fundamental_and_group_triangulate():
    group = _group()
    rng = np.random.default_rng(2)
    X = rng.uniform([-400, -500, 100], [600, 300, 1700], (30, 3))
    p = group.project(X)
    ua = group[0].undistort(p[0], pixels=True)
    ub = group[1].undistort(p[1], pixels=True)
    F = group.fundamental(0, 1)
    alg = np.einsum("ni,ij,nj->n", np.c_[ub, np.ones(30)], F, np.c_[ua, np.ones(30)])
    assert np.abs(alg).max() < 1e-6
    p[2, :10] = np.nan  # a camera that missed some points
    np.testing.assert_allclose(group.triangulate(p), X, atol=1e-6)
    err = group.reprojection_error(X, p)
    assert np.nanmax(err) < 1e-6 and np.isnan(err[2, :10]).all()


def test_camera_is_frozen():
    cam = _group()[0]
    with pytest.raises(AttributeError):
        cam.name = "x"
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0
    assert isinstance(cam.replace(name="other"), Camera)
