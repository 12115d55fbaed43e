"""What mocaplabel writes opens in the readers clinics use: ezc3d, py-c3d, kineticstoolkit (C3D) and
OpenSim (TRC), with the labels, the values, the gaps and each label's confidence where each reader
looks for them. Inputs are real: the bundled sample and a held-out walkNorm trial labelled by a real
model, and c3d-corpus files from four vendors written with their own named channels as the markers."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from mocaplabel.io import (
    confidence_from_residual,
    read_trc,
    read_trial,
    residual_from_confidence,
    write_labelled,
)
from mocaplabel.pipeline import TrialLabels, labelled_points
from services.api.demo import DEFAULT_SAMPLE
from tests.conftest import data_path
from tests.support.trials import anonymous_walknorm

c3d = pytest.importorskip("c3d")  # py-c3d
ktk = pytest.importorskip("kineticstoolkit")

# OpenSim's frame from a trial's: its vertical axis becomes Y by a proper rotation (Z up: x, z, -y)
Y_UP = {0: lambda p: p[..., [1, 0, 2]] * [1, 1, -1], 1: lambda p: p,
        2: lambda p: p[..., [0, 2, 1]] * [1, 1, -1]}
HH15 = "LASI RASI SACR LTHI RTHI LKNE RKNE LTIB RTIB LANK RANK LHEE RHEE LTOE RTOE".split()  # noqa: SIM905
CORPUS = ("Vicon.c3d", "Qualisys.c3d", "sample_02__dec_int.c3d", "sample_26__Walking_Hybrid_2.c3d")


def _input(which: str) -> Path:
    if which == "sample":
        return DEFAULT_SAMPLE
    return data_path("c3d-corpus", which)


def _pyc3d(path: Path) -> tuple[list[str], np.ndarray, int, object]:
    """(labels, frames (T, N, 5): x y z residual cameras, analog channels, reader) as py-c3d reads them.
    py-c3d only warns when its frame range (TRIAL:ACTUAL_*_FIELD) runs past the data: that fails here."""
    with warnings.catch_warnings(record=True) as seen, path.open("rb") as fh:
        warnings.simplefilter("always")  # "no analog data found" for analog-free files is harmless
        reader = c3d.Reader(fh)
        frames = np.stack([pts for _i, pts, _an in reader.read_frames()])
    past_end = [str(w.message).split("\n")[0] for w in seen if "end of file" in str(w.message)]
    assert not past_end, f"py-c3d reads past the end of {path.name}: {past_end}"
    return [s.strip() for s in reader.point_labels], frames, int(reader.analog_used), reader


def _check_c3d_readers(out: Path, src: Path, markers: list[str], expected: np.ndarray,
                       confidence: np.ndarray, rate: float, rounded: bool = False) -> None:
    """expected: (T, n, 3) mm, NaN where unlabelled; confidence (T, n), to 4 decimals when ``rounded``
    (as the CLI's JSON gives it; the file was written from the unrounded values)."""
    tol = 1e-4 if rounded else 1e-6
    seen = np.isfinite(expected).all(axis=2)
    n = len(markers)

    # ezc3d: names, values, gaps, and the MOCAPLABEL group
    e = ezc3d.c3d(str(out))
    point = e["parameters"]["POINT"]
    assert [s.strip() for s in point["LABELS"]["value"]][:n] == markers
    xyz = e["data"]["points"][:3, :n].transpose(2, 1, 0)
    np.testing.assert_allclose(xyz[seen], expected[seen], atol=1e-3)
    assert np.isnan(xyz[~seen]).all()
    group = e["parameters"]["MOCAPLABEL"]
    assert [s.strip() for s in group["MARKERS"]["value"]] == markers
    np.testing.assert_allclose(group["COVERAGE"]["value"], seen.mean(axis=0), atol=1e-6)
    mean = [confidence[seen[:, j], j].mean() if seen[:, j].any() else 0.0 for j in range(n)]
    np.testing.assert_allclose(group["MEAN_CONFIDENCE"]["value"], mean, atol=tol)

    # py-c3d: the file opens (header scale = POINT:SCALE), and the residual carries the confidence
    labels, frames, n_analog, reader = _pyc3d(out)
    assert reader.header.scale_factor == reader.point_scale == -1.0
    assert labels[:n] == markers
    assert frames.shape[0] == expected.shape[0]
    np.testing.assert_allclose(frames[:, :n, :3][seen], expected[seen], atol=1e-3)
    residual = frames[:, :n, 3]
    if rounded:  # the residual holds the confidence in hundredths
        assert np.abs(confidence_from_residual(residual[seen]) - confidence[seen]).max() <= 0.005 + tol
    else:
        np.testing.assert_array_equal(residual[seen], residual_from_confidence(confidence)[seen])
    assert (residual[~seen] == -1).all()
    assert (residual[seen] >= 1).all()  # never 0, which readers take for an interpolated point
    src_analogs = int(np.asarray(ezc3d.c3d(str(src))["data"]["analogs"]).shape[1])
    assert n_analog == src_analogs  # analogs preserved, as every reader counts them
    assert reader.get("MOCAPLABEL:RESIDUAL") is not None

    # kineticstoolkit: metres, NaN gaps, the source's rate, and the parameter group
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = ktk.read_c3d(str(out))
    pts = got["Points"]
    assert list(pts.data)[:n] == markers
    for j, name in enumerate(markers):
        assert pts.data_info[name]["Unit"] == "m"
        mm = pts.data[name][:, :3] * 1000.0
        np.testing.assert_allclose(mm[seen[:, j]], expected[seen[:, j], j], atol=1e-3)
        assert np.isnan(mm[~seen[:, j]]).all()
    np.testing.assert_allclose(np.diff(pts.time), 1.0 / rate, rtol=1e-6)
    np.testing.assert_allclose(got["C3DParameters"]["MOCAPLABEL"]["MEAN_CONFIDENCE"], mean, atol=tol)


def _check_opensim(out: Path, markers: list[str], expected: np.ndarray, rate: float, vertical: int,
                   body: bool = False) -> None:
    """body: the markers span a whole lower body, so the label-free vertical estimate must find Y."""
    opensim = pytest.importorskip("opensim")
    table = opensim.TimeSeriesTableVec3(str(out))
    assert list(table.getColumnLabels()) == markers
    assert table.getNumRows() == expected.shape[0]
    assert table.getTableMetaDataAsString("Units") == "mm"
    assert float(table.getTableMetaDataAsString("DataRate")) == pytest.approx(rate)
    times = np.array(table.getIndependentColumn())
    np.testing.assert_allclose(times, np.arange(expected.shape[0]) / rate, atol=1e-6)
    y_up = Y_UP[vertical](expected)
    seen = np.isfinite(expected).all(axis=2)
    for j, name in enumerate(markers):
        col = table.getDependentColumn(name)
        got = np.array([[col[t][k] for k in range(3)] for t in range(table.getNumRows())])
        np.testing.assert_allclose(got[seen[:, j]], y_up[seen[:, j], j], atol=1e-4)
        assert np.isnan(got[~seen[:, j]]).all()
    # and our own reader takes it back: Y is up in it, by convention and (a body) by content
    back = read_trc(out)
    assert list(back.labels) == markers and back.vertical_axis == 1
    if body:
        assert back.meta["vertical_estimate"] == 1


def _label_cli(src: Path, out: Path, model: Path) -> TrialLabels:
    """``mocaplabel label SRC --model MODEL -o OUT --json``, as a user runs it; the labels from its JSON."""
    doc = out.with_suffix(".json")
    res = subprocess.run([sys.executable, "-m", "apps.cli", "label", str(src), "--model", str(model), "-o",
                          str(out), "--json", str(doc)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    got = json.loads(doc.read_text())
    return TrialLabels(markers=tuple(got["markers"]), assignment=np.array(got["assignment"], dtype=np.int64),
                       confidence=np.array(got["confidence"], dtype=np.float64))


@pytest.mark.parametrize("which", ["sample", "walknorm"])
def test_labelled_outputs_open_in_every_reader(which: str, small_model_path: Path, tmp_path: Path) -> None:
    markers = HH15
    src = _input(which) if which == "sample" else anonymous_walknorm(tmp_path, markers)
    out = tmp_path / "labelled.c3d"
    labels = _label_cli(src, out, small_model_path)
    assert list(labels.markers) == markers
    trial = read_trial(src)
    expected, _extra = labelled_points(trial, labels)
    assert labels.coverage.mean() > 0.5  # a real labelling, not an empty file that trivially matches
    _check_c3d_readers(out, src, markers, expected, labels.confidence, trial.rate, rounded=True)

    trc = tmp_path / "labelled.trc"
    again = _label_cli(src, trc, small_model_path)
    np.testing.assert_array_equal(again.assignment, labels.assignment)
    _check_opensim(trc, markers, expected, trial.rate, trial.vertical_axis, body=True)


@pytest.mark.parametrize("name", CORPUS)
def test_corpus_outputs_open_in_every_reader(name: str, tmp_path: Path) -> None:
    """Other vendors' files (Vicon, Qualisys, DEC integer, a float Vicon with gaps) written back with
    their first five named channels as the labelled markers and a known confidence."""
    src = _input(name)
    trial = read_trial(src)
    named = [i for i, lab in enumerate(trial.labels) if not lab.startswith("*")][:5]
    markers = [trial.labels[i] for i in named]
    labelled = trial.points[:, named]
    rest = np.delete(trial.points, named, axis=1)
    n_frames = trial.n_frames
    confidence = np.linspace(0.0, 1.0, n_frames * len(named)).reshape(n_frames, len(named))
    out = tmp_path / "labelled.c3d"
    write_labelled(out, marker_names=markers, labelled=labelled, extra=rest, rate=trial.rate, source=src,
                   vertical_axis=trial.vertical_axis, confidence=confidence)
    _check_c3d_readers(out, src, markers, labelled, confidence, trial.rate)

    trc = tmp_path / "labelled.trc"
    write_labelled(trc, marker_names=markers, labelled=labelled, extra=rest, rate=trial.rate,
                   vertical_axis=trial.vertical_axis)
    _check_opensim(trc, markers, labelled, trial.rate, trial.vertical_axis)
