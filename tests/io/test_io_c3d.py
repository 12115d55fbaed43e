"""C3D reading and the labelled-C3D writer, on real trials, checked against direct ezc3d reads."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import ezc3d
import numpy as np
import pytest

import mocaplabel.io as mio
from mocaplabel.errors import TrialFormatError
from mocaplabel.io import _worker, read_trial, write_labelled_c3d
from tests.conftest import data_path

WALK = ("gait-walknorm", "walkNorm_NP1001a16.c3d")
HH15 = "LASI RASI SACR LTHI RTHI LKNE RKNE LTIB RTIB LANK RANK LHEE RHEE LTOE RTOE".split()  # noqa: SIM905


@pytest.fixture(autouse=True)
def _fresh_children():
    """Tests that swap the child program must not reuse a child started by another test."""
    _worker.shutdown()
    yield
    _worker.shutdown()


def _labels(c: dict) -> list[str]:
    point = c["parameters"]["POINT"]
    out = list(point["LABELS"]["value"])
    i = 2
    while f"LABELS{i}" in point:
        out += point[f"LABELS{i}"]["value"]
        i += 1
    return [s.strip() for s in out]


def test_public_surface() -> None:
    assert set(mio.__all__) == {
        "kind_of",
        "read_trial",
        "read_c3d",
        "read_trc",
        "write_labelled_c3d",
        "shutdown_parsers",
        "write_labelled",
        "write_labelled_trc",
        "output_format",
        "OUTPUT_FORMATS",
        "residual_from_confidence",
        "confidence_from_residual",
        "C3D_DEC",
        "C3D_INTEL",
        "C3D_MIPS",
        "C3DHeader",
        "parse_c3d_header",
        "read_c3d_header",
    }
    assert mio.kind_of(b"\x02\x50" + bytes(510)) == "c3d"
    assert mio.kind_of(b"\xef\xbb\xbfPathFileType\t4") == "trc"
    assert mio.kind_of(b"\x00\x50") is None  # no parameter block before the header: not a C3D


def test_walknorm_trial_matches_a_direct_ezc3d_read() -> None:
    path = data_path(*WALK)
    tr = read_trial(path)
    raw = ezc3d.c3d(str(path))
    point = raw["parameters"]["POINT"]
    raw_labels = _labels(raw)
    outputs = set()
    for key in ("ANGLES", "FORCES", "MOMENTS", "POWERS", "MODELED_MARKERS"):
        outputs.update(s.strip() for s in point[key]["value"])

    assert tr.rate in (150.0, 300.0) and tr.rate == float(point["RATE"]["value"][0])
    assert tr.units == "mm" and tr.vertical_axis == 2 and tr.meta["vertical_source"] == "file"
    assert tr.meta["format"] == "c3d" and tr.meta["path"] == str(path)
    assert tr.points.shape == (raw["data"]["points"].shape[2], len(raw_labels) - len(outputs), 3)
    assert not outputs & set(tr.labels), "model outputs must not be markers"
    assert {"LHipAngles", "CentreOfMass", "LGroundReactionForce"} <= set(tr.meta["dropped_model_outputs"])
    assert set(HH15) - {"SACR"} <= set(tr.labels) and "SACR" in tr.labels

    j = raw_labels.index("LASI")
    for t in (0, 100, tr.n_frames - 1):
        np.testing.assert_allclose(tr.channel("LASI")[t], raw["data"]["points"][:3, j, t])
    # pelvis height of a walking adult or child, in mm, on the file's vertical axis
    assert 600 < np.nanmedian(tr.channel("LASI")[:, 2]) < 1200


def test_metres_are_converted_to_mm() -> None:
    path = data_path("c3d-corpus", "sample_24__MotionMonitorC3D.c3d")
    tr = read_trial(path)
    raw = ezc3d.c3d(str(path))
    assert tr.units == "m" and tr.meta["units_source"] == "file"
    np.testing.assert_allclose(tr.points, raw["data"]["points"][:3].transpose(2, 1, 0) * 1000.0)
    # 'mete' is what a 4-character UNITS field keeps of 'meters'
    fp = read_trial(data_path("c3d-corpus", "sample_15__FP1.C3D"))
    assert fp.units == "mete" and 500 < np.nanmax(np.abs(fp.points)) < 5000


def test_zero_samples_with_zero_residual_are_gaps() -> None:
    path = data_path("c3d-corpus", "sample_28__type1.C3D")
    tr = read_trial(path)
    raw = ezc3d.c3d(str(path))
    j = _labels(raw).index("RASI")
    pts, res = raw["data"]["points"][:3, j].T, raw["data"]["meta_points"]["residuals"][0, j]
    zero = (pts == 0).all(axis=1) & (res == 0)
    assert zero.sum() > 0
    rasi = tr.channel("RASI")
    assert np.isnan(rasi[zero]).all()
    assert np.isfinite(rasi[~zero & (res >= 0)]).all()


def test_negative_residuals_are_gaps() -> None:
    path = data_path("gait-walknorm", "walkNorm_NP1001a16.c3d")
    raw = ezc3d.c3d(str(path))
    res = raw["data"]["meta_points"]["residuals"][0]
    j = _labels(raw).index("*156")
    assert (res[j] < 0).sum() > 0
    assert np.array_equal(np.isnan(read_trial(path).channel("*156")).all(axis=1), res[j] < 0)


def test_vertical_axis_is_estimated_when_the_file_is_silent() -> None:
    tr = read_trial(data_path("c3d-corpus", "sample_26__Walking_Hybrid_1_1.c3d"))
    assert tr.meta["vertical_source"] == "estimated" and tr.vertical_axis == 2
    # and the estimate agrees with the file on every walkNorm-style trial that states it
    for name in ("walkNorm_NP1002a07.c3d", "walkNorm_NP1025a16.c3d"):
        t = read_trial(data_path("gait-walknorm", name))
        assert t.meta["vertical_estimate"] == t.vertical_axis == 2
    run = read_trial(data_path("running", "RBDS001runT35.c3d"))  # Y_SCREEN '+Y'
    assert run.vertical_axis == 1 and run.meta["vertical_estimate"] == 1


def test_more_than_255_channels_round_trip_through_labels2(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    names = [f"M{i:03d}" for i in range(262)]
    lab = rng.uniform(-1000, 1000, (12, len(names), 3))
    lab[:, :, 2] = rng.uniform(0, 1800, (12, len(names)))
    ext = rng.uniform(0, 1000, (12, 40, 3))
    out = write_labelled_c3d(tmp_path / "big.c3d", marker_names=names, labelled=lab, extra=ext, rate=100.0)
    raw = ezc3d.c3d(str(out))
    assert "LABELS2" in raw["parameters"]["POINT"]
    tr = read_trial(out)
    assert tr.labels == (*names, *(f"*{i}" for i in range(40)))
    np.testing.assert_allclose(tr.channel("M261"), lab[:, 261], atol=1e-3)


def _walk_outputs(tr):
    lab = np.stack([tr.channel(n) for n in HH15], axis=1).copy()
    lab[10:20, HH15.index("LTHI")] = np.nan  # unlabelled for a while
    ext = np.full((tr.n_frames, 3, 3), np.nan)
    ext[:, 0] = tr.channel("LFHD")
    ext[5:, 1] = tr.channel("C7")[5:]
    return lab, ext


def test_writer_contract_on_a_walknorm_source(tmp_path: Path) -> None:
    src = data_path(*WALK)
    tr = read_trial(src)
    lab, ext = _walk_outputs(tr)
    out = write_labelled_c3d(
        tmp_path / "out.c3d", marker_names=HH15, labelled=lab, extra=ext, rate=tr.rate, source=src
    )
    got, orig = ezc3d.c3d(str(out)), ezc3d.c3d(str(src))
    names = _labels(got)
    point = got["parameters"]["POINT"]

    assert names[:18] == [*HH15, "*0", "*1", "*2"]
    assert point["UNITS"]["value"] == ["mm"]
    assert got["data"]["points"].shape[2] == orig["data"]["points"].shape[2] == tr.n_frames
    res = got["data"]["meta_points"]["residuals"][0]
    xyz = got["data"]["points"][:3]
    k = HH15.index("LTHI")
    assert (res[k, 10:20] == -1).all() and np.isnan(xyz[:, k, 10:20]).all()
    assert (res[k, :10] >= 0).all()
    np.testing.assert_allclose(xyz[:, : len(HH15)].transpose(2, 1, 0)[:10], lab[:10], atol=1e-3)
    assert (res[16, :5] == -1).all() and (res[16, 5:] >= 0).all()  # '*1' starts at frame 5
    assert (res[17] == -1).all()  # '*2' is all padding

    assert np.array_equal(got["data"]["analogs"], orig["data"]["analogs"])
    for group in ("FORCE_PLATFORM", "EVENT", "ANALOG", "SUBJECTS", "PROCESSING"):
        for key, param in orig["parameters"][group].items():
            if key != "__METADATA__":
                assert np.array_equal(
                    np.asarray(param["value"]), np.asarray(got["parameters"][group][key]["value"])
                ), f"{group}:{key}"
    assert set(orig["parameters"]) <= set(got["parameters"])
    # model outputs follow the new channels, under their names, with their values
    orig_names = _labels(orig)
    for key in ("ANGLES", "FORCES", "MOMENTS", "POWERS", "MODELED_MARKERS"):
        assert set(point[key]["value"]) <= set(names[18:])
    i, j = names.index("LKneeAngles"), orig_names.index("LKneeAngles")
    np.testing.assert_array_equal(xyz[:, i], orig["data"]["points"][:3, j])
    assert len(names) == 18 + len(tr.meta["dropped_model_outputs"])


def test_written_file_reads_back_as_the_labelled_trial(tmp_path: Path) -> None:
    src = data_path(*WALK)
    tr = read_trial(src)
    lab, ext = _walk_outputs(tr)
    out = write_labelled_c3d(
        tmp_path / "o.c3d", marker_names=HH15, labelled=lab, extra=ext, rate=tr.rate, source=src
    )
    back = read_trial(out)
    assert back.labels == (*HH15, "*0", "*1", "*2")
    np.testing.assert_allclose(back.points[:, : len(HH15)], lab, atol=1e-3)
    assert back.rate == tr.rate and back.vertical_axis == 2


def test_fresh_file_from_a_trc_source(tmp_path: Path) -> None:
    src = data_path("motions-expert1", "walking1.trc")
    tr = read_trial(src)
    names = list(tr.labels[:5])
    out = write_labelled_c3d(
        tmp_path / "t.c3d",
        marker_names=names,
        labelled=tr.points[:, :5],
        extra=tr.points[:, 5:],
        rate=tr.rate,
        source=src,
        vertical_axis=1,
    )
    got = ezc3d.c3d(str(out))
    point = got["parameters"]["POINT"]
    assert float(point["RATE"]["value"][0]) == 100.0
    assert point["Y_SCREEN"]["value"] == ["+Y"] and point["UNITS"]["value"] == ["mm"]
    assert _labels(got) == names + [f"*{i}" for i in range(tr.points.shape[1] - 5)]
    assert got["data"]["analogs"].shape[1] == 0
    back = read_trial(out)
    assert back.vertical_axis == 1 and back.meta["vertical_source"] == "file"


def test_writer_refuses_inconsistent_arguments_and_leaves_no_file(tmp_path: Path) -> None:
    src = data_path(*WALK)
    tr = read_trial(src)
    lab, ext = _walk_outputs(tr)
    out = tmp_path / "keep.c3d"
    out.write_bytes(b"previous result")
    with pytest.raises(ValueError, match="frames"):
        write_labelled_c3d(
            out, marker_names=HH15, labelled=lab[:-1], extra=ext[:-1], rate=tr.rate, source=src
        )
    with pytest.raises(ValueError, match="rate"):
        write_labelled_c3d(out, marker_names=HH15, labelled=lab, extra=ext, rate=99.0, source=src)
    with pytest.raises(ValueError, match="model outputs"):
        names = [*HH15[:-1], "LKneeAngles"]
        write_labelled_c3d(out, marker_names=names, labelled=lab, extra=ext, rate=tr.rate, source=src)
    with pytest.raises(ValueError, match=r"\(T, 15, 3\)"):
        write_labelled_c3d(out, marker_names=HH15, labelled=lab[:, :3], extra=ext, rate=tr.rate)
    with pytest.raises(ValueError, match="unique"):
        write_labelled_c3d(out, marker_names=["A", "A"], labelled=lab[:, :2], extra=ext, rate=100.0)
    assert out.read_bytes() == b"previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.c3d"]


def _fake_child(tmp_path: Path, body: str) -> Path:
    script = tmp_path / "fake_child.py"
    script.write_text("import sys, os, time, ctypes\nfor line in sys.stdin:\n" + body)
    return script


def test_a_crashing_parser_is_an_error_not_a_crash(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = data_path(*WALK)
    monkeypatch.setattr(_worker, "CHILD_SCRIPT", _fake_child(tmp_path, "    ctypes.string_at(0)\n"))
    with pytest.raises(TrialFormatError, match=r"walkNorm_NP1001a16\.c3d: .*crashed \(SIGSEGV\)"):
        read_trial(src)
    out = tmp_path / "o.c3d"
    tr_shape = (3, len(HH15), 3)
    with pytest.raises(TrialFormatError, match="crashed"):
        write_labelled_c3d(
            out, marker_names=HH15, labelled=np.zeros(tr_shape), extra=np.zeros((3, 0, 3)), rate=1.0
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fake_child.py"]
    monkeypatch.undo()
    assert read_trial(src).n_frames > 0  # the caller lives on and the real parser still works


def test_a_hanging_parser_times_out(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_worker, "CHILD_SCRIPT", _fake_child(tmp_path, "    time.sleep(60)\n"))
    t0 = time.monotonic()
    with pytest.raises(TrialFormatError, match=r"did not finish within 0\.5 s"):
        read_trial(data_path(*WALK), timeout=0.5)
    assert time.monotonic() - t0 < 10
    assert not _worker._idle  # a child that timed out is killed, never reused


def test_a_parser_that_cannot_start_is_explained(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    script = tmp_path / "fake_child.py"
    script.write_text("import sys\nsys.stderr.write('ModuleNotFoundError: ezc3d\\n')\nsys.exit(3)\n")
    monkeypatch.setattr(_worker, "CHILD_SCRIPT", script)
    with pytest.raises(TrialFormatError, match=r"exited with code 3 \(ModuleNotFoundError: ezc3d\)"):
        read_trial(data_path(*WALK))


def test_children_are_reused_after_success_and_replaced_after_failure() -> None:
    read_trial(data_path(*WALK))
    first = _worker._idle[0].proc.pid
    read_trial(data_path("c3d-corpus", "sample_02__pc_real.c3d"))
    assert [c.proc.pid for c in _worker._idle] == [first]
    with pytest.raises(TrialFormatError, match="MIPS"):
        read_trial(data_path("c3d-corpus", "sample_02__sgi_real.c3d"))
    assert not _worker._idle  # the child that raised is not trusted again
    read_trial(data_path(*WALK))
    assert _worker._idle[0].proc.pid != first


@pytest.mark.skipif(sys.platform != "linux", reason="the address-space cap is Linux behaviour")
def test_a_file_that_makes_ezc3d_allocate_without_bound_fails_fast() -> None:
    # in-process, ezc3d takes ~20 s and 12.6 GB on this file before it gives up
    t0 = time.monotonic()
    with pytest.raises(TrialFormatError, match=r"sample_18__bad_parameter_section\.c3d: .*bad_alloc"):
        read_trial(data_path("c3d-corpus", "sample_18__bad_parameter_section.c3d"))
    assert time.monotonic() - t0 < 5


@pytest.mark.parametrize(("name", "words"), [
    ("sample_01__Eb015si.c3d", "written on an SGI/MIPS machine"),
    ("sample_18__bad_parameter_section.c3d", "describe far more data than the file holds"),
    ("sample_29__Facial-Sing.c3d", "not standard C3D"),
])
def test_files_ezc3d_refuses_are_named_in_plain_words(name: str, words: str) -> None:
    """Three corpus files ezc3d cannot read: the one line says what is wrong with the file, not the
    parser's advice to its programmers (open a GitHub issue, set ignoreBadFormatting)."""
    with pytest.raises(TrialFormatError) as err:
        read_trial(data_path("c3d-corpus", name))
    msg = str(err.value)
    assert words in msg and "cannot be read as C3D" in msg, msg
    assert not any(s in msg for s in ("GitHub", "ignoreBadFormatting", "RuntimeError", "OSError")), msg
