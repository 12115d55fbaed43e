"""The chapter-5 protocol on a real (small) model trained on four subjects.

The labelled trial is another trial of a training subject: these tests check the protocol and the rules,
and a fast model on four subjects does not generalise to a new one (bench_ensemble measures that)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from mocaplabel.evaluation import evaluate, grid_tables, make_clouds, marker_table, score
from mocaplabel.labelling import Labeller, LabellingOptions
from tests.conftest import data_path, walknorm_trial

TRAIN = ("walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d", "walkNorm_NP1004a05.c3d",
         "walkNorm_NP1005a05.c3d")
TEST = "walkNorm_NP1002a12.c3d"
PARTIAL = (("LASI", "RASI", "SACR", "LTHI"), ("LASI", "RASI", "SACR", "RTHI"),
           ("LKNE", "LTIB", "LANK", "LHEE"))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from mocaplabel import model_io
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.markers import load_marker_model
    from mocaplabel.training import TrainConfig, train

    mm = load_marker_model("helen-hayes-15")
    model = train([walknorm_trial(f) for f in TRAIN], mm,
                  TrainConfig.fast(partial_subsets=PARTIAL))
    path = tmp_path_factory.mktemp("model") / "small.model"
    model_io.save(model, path)
    frames, _ = labelled_frames([walknorm_trial(TEST)], mm, 2)
    return model, frames, path


def test_score_follows_the_thesis_definitions() -> None:
    truth = np.array([[0, 1, -1, 2], [0, -1, 1, 2]])
    got = np.array([[0, 3, -1, -1], [0, -1, 1, 2]])  # one wrong, one false occlusion
    s = score(got, truth)
    assert s["total"]["assigned"] == 5 and s["total"]["wrong"] == 1
    assert s["rates"]["fa"] == pytest.approx(1 / 5)
    # FO: present-but-unassigned over all unassigned (marker 3 in frame 0; unassigned: 3 cells)
    assert s["rates"]["fo"] == pytest.approx(1 / 3)
    assert s["rates"]["recall"] == pytest.approx(4 / 6) and s["rates"]["precision"] == pytest.approx(4 / 5)


def test_without_occlusion_the_full_solver_labels_unseen_frames(trained) -> None:
    model, frames, _ = trained
    r = evaluate(model, frames, occlusions=0, ghosts=0, n_frames=300)
    assert r["rates"]["fa"] < 0.005 and r["rates"]["recall"] > 0.9
    assert len(r["per_marker"]["wrong"]) == 15 and r["frames"] == 300


def test_batched_labelling_is_the_per_frame_labelling(trained) -> None:
    model, frames, _ = trained
    cl = make_clouds(frames, occlusions=2, ghosts=2, n_frames=60, seed=1)
    labeller = Labeller(model)
    a, c = labeller.label_frames(cl.points, cl.offsets)
    for f in range(cl.n_frames):
        one = labeller.label_frame(cl.frame(f))
        assert np.array_equal(one.assignment, a[f]) and np.allclose(one.confidence, c[f])


def test_rules_and_grid(trained) -> None:
    model, frames, _ = trained
    base = evaluate(model, frames, occlusions=2, ghosts=2, n_frames=300, seed=2)
    checked = evaluate(model, frames, occlusions=2, ghosts=2, n_frames=300, seed=2,
                       options=LabellingOptions(rules={"full_check": True}))
    assert checked["total"]["wrong"] <= base["total"]["wrong"]
    assert checked["total"]["assigned"] <= base["total"]["assigned"]
    g = evaluate(model, frames, occlusions=2, ghosts=2, n_frames=100, grid=True, grid_occlusions=(1, 3))
    cells = {(c["occlusions"], c["target"]): c for c in g["grid"]}
    assert len(cells) == 8
    # 300 hit-rate frames cannot show a 99.999 % solver: with occlusions nobody may vote, nothing is assigned
    assert cells[(3, 0.99999)]["recall"] == 0.0
    assert "| LASI |" in marker_table(g) and "False occlusions rate" in grid_tables(g)


def test_cli_eval_writes_report_and_plot(trained, tmp_path) -> None:
    from apps.cli import main

    _, _, path = trained
    png, js = tmp_path / "fafo.png", tmp_path / "report.json"
    res = CliRunner().invoke(main, ["eval", "--model", str(path), str(data_path("gait-walknorm", TEST)),
                                    "--frames", "80", "--step", "4", "--plot", str(png), "--json", str(js)])
    assert res.exit_code == 0, res.output
    assert "FA " in res.output and "| Average |" in res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(json.loads(js.read_text())["grid"]) == 20
