"""The labelled writers' own promises: confidence round-trips through the residual, a relabelled output
keeps one MOCAPLABEL group, a fresh C3D (TRC or 2D source) opens in py-c3d, the TRC writer refuses bad
arguments without leaving a file, and the format follows the output's name."""

from __future__ import annotations

import warnings
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from mocaplabel.errors import TrialFormatError
from mocaplabel.io import (
    confidence_from_residual,
    output_format,
    read_trc,
    read_trial,
    residual_from_confidence,
    write_labelled,
    write_labelled_trc,
)
from services.api.demo import DEFAULT_SAMPLE
from tests.conftest import data_path

c3d = pytest.importorskip("c3d")


def _pyc3d_residuals(path: Path) -> np.ndarray:
    with path.open("rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.stack([pts[:, 3] for _i, pts, _a in c3d.Reader(fh).read_frames()])


def test_confidence_round_trips_through_the_residual_in_hundredths() -> None:
    conf = np.linspace(0, 1, 1001)
    res = residual_from_confidence(conf)
    assert res.min() == 1.0 and res.max() == 101.0 and np.all(res == np.rint(res))
    assert np.abs(confidence_from_residual(res) - conf).max() <= 0.005 + 1e-12
    assert np.isnan(confidence_from_residual(np.array([-1.0, 0.0]))).all()  # unlabelled, modelled
    assert residual_from_confidence(np.array([np.nan, 1.5, -0.2])).tolist() == [101.0, 1.0, 101.0]


def test_relabelling_an_output_rewrites_its_mocaplabel_group(tmp_path: Path) -> None:
    tr = read_trial(DEFAULT_SAMPLE)
    names = ["A", "B", "C"]
    kw = {"marker_names": names, "labelled": tr.points[:, :3], "extra": tr.points[:, 3:], "rate": tr.rate}
    low, high = np.full((tr.n_frames, 3), 0.2), np.full((tr.n_frames, 3), 0.9)
    first = write_labelled(tmp_path / "one.c3d", source=DEFAULT_SAMPLE, confidence=low, **kw)
    second = write_labelled(tmp_path / "two.c3d", source=first, confidence=high, **kw)
    e = ezc3d.c3d(str(second))
    group = e["parameters"]["MOCAPLABEL"]
    np.testing.assert_allclose(group["MEAN_CONFIDENCE"]["value"], [0.9, 0.9, 0.9])
    assert [s.strip() for s in group["MARKERS"]["value"]] == names
    assert list(e["parameters"]).count("MOCAPLABEL") == 1
    res = _pyc3d_residuals(second)[:, :3]
    seen = np.isfinite(tr.points[:, :3]).all(axis=2)
    assert (res[seen] == 11.0).all() and (res[~seen] == -1).all()


def test_a_fresh_c3d_from_a_trc_source_opens_in_py_c3d(tmp_path: Path) -> None:
    src = data_path("motions-expert1", "walking1.trc")
    tr = read_trial(src)
    conf = np.full((tr.n_frames, 4), 0.5)
    out = write_labelled(tmp_path / "t.c3d", marker_names=list(tr.labels[:4]), labelled=tr.points[:, :4],
                         extra=tr.points[:, 4:], rate=tr.rate, source=src, vertical_axis=1, confidence=conf)
    with out.open("rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = c3d.Reader(fh)
        assert reader.header.scale_factor == reader.point_scale == -1.0
        assert [s.strip() for s in reader.point_labels][:4] == list(tr.labels[:4])
    res = _pyc3d_residuals(out)[:, :4]
    seen = np.isfinite(tr.points[:, :4]).all(axis=2)
    assert (res[seen] == 51.0).all()


def test_trc_writer_refuses_bad_arguments_and_leaves_no_file(tmp_path: Path) -> None:
    pts = np.zeros((5, 2, 3))
    out = tmp_path / "keep.trc"
    out.write_text("previous result")
    cases = [
        ({"marker_names": ["A"], "labelled": pts, "rate": 100.0}, ValueError, r"\(T, 1, 3\)"),
        ({"marker_names": ["A", "A"], "labelled": pts, "rate": 100.0}, ValueError, "unique"),
        ({"marker_names": ["A", "B\tC"], "labelled": pts, "rate": 100.0}, ValueError, "tabs"),
        ({"marker_names": ["A", "B"], "labelled": pts[:0], "rate": 100.0}, ValueError, "no frames"),
        ({"marker_names": ["A", "B"], "labelled": pts, "rate": 0.0}, ValueError, "rate"),
        ({"marker_names": ["A", "B"], "labelled": pts, "rate": 100.0, "vertical_axis": 3}, ValueError,
         "vertical"),
    ]
    for kwargs, exc, match in cases:
        with pytest.raises(exc, match=match):
            write_labelled_trc(out, **kwargs)
    with pytest.raises(TrialFormatError, match="folder does not exist"):
        write_labelled_trc(tmp_path / "missing" / "x.trc", marker_names=["A", "B"], labelled=pts, rate=100.0)
    assert out.read_text() == "previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.trc"]


def test_trc_round_trip_keeps_names_rate_gaps_and_values_in_y_up(tmp_path: Path) -> None:
    tr = read_trial(data_path("gait-walknorm", "walkNorm_NP1001a16.c3d"))
    names = ["LASI", "RASI", "LHEE", "RTOE"]
    pts = tr.points[:, [tr.labels.index(m) for m in names]].copy()
    pts[10:20, 3] = np.nan  # the last marker missing: the row must still hold every column
    out = write_labelled(tmp_path / "w.TRC", marker_names=names, labelled=pts, extra=pts[:, :0], rate=tr.rate,
                         vertical_axis=tr.vertical_axis, source=None, confidence=None)
    assert output_format(out) == "trc"
    back = read_trc(out)
    assert list(back.labels) == names and back.rate == tr.rate and back.n_frames == tr.n_frames
    assert tr.vertical_axis == 2
    expected = pts[..., [0, 2, 1]] * [1, 1, -1]  # Z up -> Y up
    np.testing.assert_allclose(back.points, expected, atol=1e-4, equal_nan=True)
    lines = out.read_text().splitlines()
    assert all(len(line.split("\t")) == 2 + 3 * len(names) + 1 for line in lines[6:])
