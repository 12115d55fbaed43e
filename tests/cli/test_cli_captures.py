"""`mocaplabel train` on real captures: the marker model built from the trials' own markers."""

from __future__ import annotations

import json
from pathlib import Path

from tests.cli.test_cli_core import _anonymous_input, run
from tests.conftest import data_path


def test_train_markers_auto_builds_the_marker_model_from_the_trials(tmp_path: Path) -> None:
    """A Vicon lower-body trial (Subject: prefixes, two unlabelled channels): 16 physical markers."""
    src = data_path("gait-other-labs", "sample_25__analogfpscale03.c3d")
    out = tmp_path / "auto.model"
    res = run("train", "--fast", "--markers", "auto", str(src), "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert "marker model auto-16: LASI RASI LPSI RPSI" in res.stdout
    from mocaplabel import model_io

    model = model_io.load(out)
    assert model.marker_model.name == "auto-16" and "LFIB" in model.marker_model.markers
    assert not any(m.startswith("*") for m in model.marker_model.markers)


def test_train_markers_auto_refuses_unlabelled_trials(tmp_path: Path) -> None:
    """An anonymous capture (every channel ``*N``) has no marker to learn: one line, exit 2."""
    _src, anon = _anonymous_input(tmp_path)
    res = run("train", "--fast", "--markers", "auto", str(anon), "-o", str(tmp_path / "x.model"))
    assert res.returncode == 2
    last = res.stderr.strip().splitlines()[-1]  # above it: the reading progress bar
    assert "Traceback" not in res.stderr and "shared by" not in last and "0 physical marker(s)" in last


def test_label_markers_needs_a_motion_of_the_store(tmp_path: Path) -> None:
    src = data_path("gait-other-labs", "sample_25__analogfpscale03.c3d")
    res = run("label", str(src), "--model", "x.model", "--markers", "plug-in-gait-39", "-o",
              str(tmp_path / "o.c3d"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert "give it with --motion" in line


def test_label_markers_without_a_model_for_them_says_how_to_train_one(tmp_path: Path) -> None:
    """A fresh store ships the built-in marker models' gait models only: asking for a lab's own marker
    model nobody trained is a clear refusal."""
    src = data_path("gait-other-labs", "sample_25__analogfpscale03.c3d")
    store = f"sqlite:///{tmp_path / 'store.db'}"
    res = run("label", str(src), "--motion", "gait", "--markers", "my-lab-62", "--store", store,
              "-o", str(tmp_path / "o.c3d"))
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "no model for marker model 'my-lab-62'" in res.stderr.strip().splitlines()[-1]


def test_label_prints_why_coverage_is_low(tmp_path: Path, small_model_path: Path) -> None:
    """The raw walkNorm export (140 channels a frame, 64 of them physical markers; the computed points such
    as PELO are no candidates and are not counted) through the 15-marker model: the summary line is
    followed by the core's own sentences (TrialLabels.explanation), and --json carries the same list."""
    src = data_path("gait-walknorm", "walkNorm_NP1005a05.c3d")
    out, js = tmp_path / "o.c3d", tmp_path / "o.json"
    res = run("label", str(src), "--model", str(small_model_path), "-o", str(out), "--json", str(js))
    assert res.returncode == 0, res.stderr
    lines = [line.strip() for line in res.stdout.splitlines()]
    why = [line[len("why: "):] for line in lines if line.startswith("why: ")]
    assert any("frames hold 64 points while the model knows 15 markers" in s for s in why), res.stdout
    assert json.loads(js.read_text())["explanation"] == why
