"""`mocaplabel calibrate`: a lab's candidate model from a shared model and one of the lab's trials."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from apps.cli import main
from mocaplabel import model_io
from mocaplabel.dataset import labelled_frames
from mocaplabel.evaluation import make_clouds
from mocaplabel.io import read_trial
from mocaplabel.labelling import Labeller
from mocaplabel.markers import load_marker_model
from mocaplabel.training import TrainConfig
from tests.conftest import TRAIN_TRIALS, data_path, trained_model_bytes

LAB_TRIAL = ("gait-other-labs", "pyCGM2_lower_limb_CGM24_Walking01.c3d")


@pytest.fixture(scope="module")
def shared_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small shared model (two walkNorm subjects, fast settings) that lists its training trials;
    trained once per session (tests/api/test_api_calibrate.py registers the same model)."""
    path = tmp_path_factory.mktemp("shared") / "shared.model"
    path.write_bytes(trained_model_bytes(TRAIN_TRIALS[:2], dataclasses.replace(TrainConfig.fast(), step=12)))
    return path


def _labelled_share(model, frames: np.ndarray) -> float:
    cl = make_clouds(frames, occlusions=0, ghosts=0, seed=3)
    a, _ = Labeller(model).label_frames(cl.points, cl.offsets)  # what eval and production call
    return float((a >= 0).mean())


def test_calibrate_builds_a_candidate_that_knows_the_lab(shared_model: Path, tmp_path: Path) -> None:
    out = tmp_path / "lab.model"
    lab_file = str(data_path(*LAB_TRIAL))
    res = CliRunner().invoke(main, ["calibrate", "--fast", "--model", str(shared_model), "--data",
                                    str(data_path()), "-o", str(out), lab_file])
    assert res.exit_code == 0, res.output
    assert "1 lab trial" in res.output
    # the fit report a lab manager reads: pyCGM2's shank wand is outside walkNorm's placement
    fit = next(line for line in res.output.splitlines() if line.startswith("lab fit before calibrating"))
    assert "calibrate this lab: outside the model's training ranges" in fit
    cand, base = model_io.load(out), model_io.load(shared_model)
    lineage = cand.meta["lab_calibration"]
    assert lineage["lab_trials"] == ["/".join(LAB_TRIAL)]
    assert lineage["fit_before"]["outside"]["shank_wand_height"] > 0.5
    lo, hi = cand.meta["placement_ranges"]["shank_wand_height"]  # what the candidate has now seen
    assert lo < 150 and hi > 200  # walkNorm subjects below, pyCGM2 (200.7 mm) its top
    assert lineage["base_training_trials"] == base.meta["training"]["trials"]
    # the variation is narrowed to this lab's placement: pyCGM2's shank wand, not walkNorm's
    lo, hi = lineage["variation"]["ranges"]["shank_wand_height"]
    assert lo < 201 < hi and lo > 120
    assert cand.meta["training"]["config"]["variation"]["variants"] == 2
    # and the candidate labels the lab's clean frames the shared model cannot
    frames, _ = labelled_frames([read_trial(lab_file)], load_marker_model("helen-hayes-15"), 2)
    frames = frames[np.isfinite(frames).all(axis=(1, 2))]
    assert _labelled_share(base, frames) < 0.3 < _labelled_share(cand, frames)


def test_calibrate_refuses_what_it_cannot_use(shared_model: Path, tmp_path: Path) -> None:
    lab_file = str(data_path(*LAB_TRIAL))
    res = CliRunner().invoke(main, ["calibrate", "--model", str(shared_model), "-o", str(tmp_path / "x"),
                                    *[lab_file] * 4])
    assert res.exit_code == 2 and "1 to 3" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(main, ["calibrate", "--model", str(shared_model), "--data", str(tmp_path),
                                    "-o", str(tmp_path / "x"), lab_file])
    assert res.exit_code == 2 and "point --data at the shared data folder" in res.output
    coda = str(data_path("gait-other-labs", "codamotion_gaitwands_19970212.c3d"))
    res = CliRunner().invoke(main, ["calibrate", "--model", str(shared_model), "--data", str(data_path()),
                                    "-o", str(tmp_path / "x"), coda])
    assert res.exit_code == 2 and "LTHI" in res.output and len(res.output.strip().splitlines()) == 1


def test_calibrate_check_reports_the_lab_fit_without_training(shared_model: Path, tmp_path: Path) -> None:
    """What a lab manager runs first: how far the lab's placement sits from the shared model's, per
    quantity and marker, and whether to calibrate; nothing is trained or written."""
    lab_file = str(data_path(*LAB_TRIAL))
    res = CliRunner().invoke(main, ["calibrate", "--check", "--model", str(shared_model), "--data",
                                    str(data_path()), "-o", str(tmp_path / "x.model"), lab_file])
    assert res.exit_code == 0, res.output
    head, *rows = res.output.strip().splitlines()
    assert head.startswith("lab fit (1 trial(s), 493 frames): calibrate this lab")
    shank = next(r for r in rows if "shank wand height" in r)
    assert "LTIB/RTIB" in shank and float(shank.split("%")[0].split()[-1]) > 50
    assert len(rows) == 13 and not (tmp_path / "x.model").exists()
