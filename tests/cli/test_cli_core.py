"""`mocaplabel train` and `mocaplabel label`: the output contract read back with ezc3d, and error paths."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import ezc3d
import numpy as np
import pytest

from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, data_path

MARKERS = (
    "LASI", "RASI", "SACR", "LTHI", "RTHI", "LKNE", "RKNE", "LTIB", "RTIB", "LANK", "RANK", "LHEE", "RHEE",
    "LTOE", "RTOE",
)


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "apps.cli", *args], capture_output=True, text=True,
                          timeout=600)


def _labels(c: ezc3d.c3d) -> list[str]:
    p = c["parameters"]["POINT"]
    return [s.strip() for s in p["LABELS"]["value"] + (p["LABELS2"]["value"] if "LABELS2" in p else [])]


def test_train_cli_writes_a_model(tmp_path: Path) -> None:
    files = [str(data_path("gait-walknorm", n)) for n in TRAIN_TRIALS[:4]]
    out = tmp_path / "m.model"
    res = run("train", "--fast", "--motion", "gait", "--markers", "helen-hayes-15", *files, "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert "weak classifiers" in res.stdout
    from mocaplabel import model_io

    model = model_io.load(out)
    assert model.marker_model.markers == MARKERS
    assert len(model.meta["training"]["trials"]) == 4


def _anonymous_input(tmp_path: Path) -> tuple[Path, Path]:
    """The held-out trial as a capture system would send it: the 15 markers as anonymous channels in a
    shuffled order, plus one static reflection on the floor; analogs, force plates, events kept."""
    from mocaplabel.io import read_trial, write_labelled_c3d

    src = data_path("gait-walknorm", HELD_OUT_TRIALS[0])
    trial = read_trial(src)
    pts = np.stack([trial.channel(m) for m in MARKERS], axis=1)
    perm = np.random.default_rng(0).permutation(15)
    reflection = np.broadcast_to(np.array([400.0, 300.0, 5.0]), (trial.n_frames, 1, 3))
    anon = tmp_path / "anonymous.c3d"
    write_labelled_c3d(anon, marker_names=[], labelled=np.zeros((trial.n_frames, 0, 3)),
                       extra=np.concatenate([pts[:, perm], reflection], axis=1), rate=trial.rate,
                       source=src, vertical_axis=trial.vertical_axis)
    return src, anon


def test_label_cli_output_contract(small_model_path: Path, tmp_path: Path) -> None:
    src, anon = _anonymous_input(tmp_path)
    out = tmp_path / "out.c3d"
    js = tmp_path / "out.json"
    res = run("label", str(anon), "--model", str(small_model_path), "-o", str(out), "--json", str(js))
    assert res.returncode == 0, res.stderr
    c_in, c_out = ezc3d.c3d(str(src)), ezc3d.c3d(str(out))
    labels = _labels(c_out)
    assert tuple(labels[:15]) == MARKERS
    pts = c_out["data"]["points"]
    res_out = c_out["data"]["meta_points"]["residuals"][0]
    assert pts.shape[2] == c_in["data"]["points"].shape[2]
    # unlabelled samples: NaN with residual -1; labelled ones: a real point of the input
    nan = ~np.isfinite(pts[:3]).all(axis=0)
    assert np.all(res_out[nan] == -1)
    assert nan[:15].mean() < 0.2  # the small model labels most of a held-out subject's markers
    # every labelled point is one of the input's points in that frame, and sits where the truth is
    truth = {lab.strip(): i for i, lab in enumerate(_labels(c_in))}
    ok = ~nan[:15]
    for j, name in enumerate((*MARKERS[:2], *MARKERS[5:7])):
        k = MARKERS.index(name)
        want = c_in["data"]["points"][:3, truth[name]]
        got = pts[:3, k]
        assert np.allclose(got[:, ok[k]], want[:, ok[k]], atol=1e-3), name
        del j
    extras = [lab for lab in labels[15:] if lab.startswith("*")]
    assert extras and extras[0] == "*0"
    # the floor reflection is never a marker and survives as an extra channel
    refl = [k for k, lab in enumerate(labels) if lab.startswith("*")
            and np.allclose(pts[:3, k][:, np.isfinite(pts[0, k])], [[400.0], [300.0], [5.0]])]
    assert refl and np.isfinite(pts[0, refl[0]]).all()
    # analogs and events untouched
    assert np.array_equal(c_in["data"]["analogs"], c_out["data"]["analogs"])
    if "EVENT" in c_in["parameters"]:
        ev_in, ev_out = c_in["parameters"]["EVENT"], c_out["parameters"]["EVENT"]
        assert ev_in["LABELS"]["value"] == ev_out["LABELS"]["value"]
    assert js.stat().st_size > 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["label", "/nonexistent.c3d", "--model", "x.model", "-o", "o.c3d"], "no such file"),
        (["train", "--markers", "no-such-model", "-o", "o.model", "README.md"], "unknown marker model"),
    ],
)
def test_cli_errors_are_one_line_exit_2(args: list[str], message: str) -> None:
    res = run(*args)
    assert res.returncode == 2
    assert message in res.stderr
    assert "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_label_cli_refuses_bad_inputs(small_model_path: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"\x02\x50" + b"\x00" * 100)  # C3D magic, nothing behind it
    res = run("label", str(bad), "--model", str(small_model_path), "-o", str(tmp_path / "o.c3d"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert not (tmp_path / "o.c3d").exists()
    model = tmp_path / "broken.model"
    model.write_text("{}")
    src = data_path("gait-walknorm", HELD_OUT_TRIALS[0])
    res = run("label", str(src), "--model", str(model), "-o", str(tmp_path / "o.c3d"))
    assert res.returncode == 2 and "not a mocaplabel model" in res.stderr


def test_label_cli_from_2d_frames_and_calibration(small_model_path: Path, tmp_path: Path) -> None:
    """2D -> labelled C3D in one call: a simulated 6-camera rig filming a held-out subject's markers."""
    src, anon = _anonymous_input(tmp_path)
    rig = tmp_path / "rig"
    res = run("simulate-rig", str(anon), "-o", str(rig), "--cameras", "6", "--seed", "1")
    assert res.returncode == 0, res.stderr
    frames = next(p for p in rig.iterdir() if p.name.startswith("frames2d"))
    cal = next(p for p in rig.iterdir() if p.name.startswith("calibration"))
    out = tmp_path / "from2d.c3d"
    res = run("label", str(frames), "--calibration", str(cal), "--model", str(small_model_path),
              "-o", str(out))
    assert res.returncode == 0, res.stderr
    c_in, c_out = ezc3d.c3d(str(src)), ezc3d.c3d(str(out))
    assert tuple(_labels(c_out)[:15]) == MARKERS
    truth = {lab: i for i, lab in enumerate(_labels(c_in))}
    got = c_out["data"]["points"][:3, :15]
    want = c_in["data"]["points"][:3, [truth[m] for m in MARKERS]]
    ok = np.isfinite(got).all(axis=0)
    assert ok.mean() > 0.5
    err = np.linalg.norm(got - want, axis=0)[ok]
    assert np.median(err) < 3.0 and np.quantile(err, 0.999) < 30.0  # right markers, triangulation noise only


def test_train_registers_in_the_store_and_label_uses_the_motions_production(tmp_path: Path) -> None:
    store = f"sqlite:///{tmp_path / 'store.db'}"
    files = [str(data_path("gait-walknorm", n)) for n in TRAIN_TRIALS[:4]]
    res = run("train", "--fast", "--store", store, *files)
    assert res.returncode == 0, res.stderr
    from models_store.default import shipped_marker_models

    shipped = len(shipped_marker_models("gait"))  # v1.. are the shipped models, installed on first use
    assert f"registered gait version {shipped + 1}" in res.stdout
    listing = run("models", "list", "--store", store)
    assert "production=v1" in listing.stdout and f" {shipped + 1} " in listing.stdout
    _src, anon = _anonymous_input(tmp_path)
    out = tmp_path / "by-motion.c3d"
    res = run("label", str(anon), "--motion", "gait", "--store", store, "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert tuple(_labels(ezc3d.c3d(str(out)))[:15]) == MARKERS
    res = run("label", str(anon), "--motion", "running", "--store", store, "-o", str(out))
    assert res.returncode == 2 and "unknown motion" in res.stderr and "Traceback" not in res.stderr
