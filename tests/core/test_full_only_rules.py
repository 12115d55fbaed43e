"""A model with only a full solver: the target hit rate and confidence rules govern its answers too, so the
Tables 5.4/5.5 grid is not one column repeated, and ``label`` agrees with the batched path."""

from __future__ import annotations

import dataclasses

import numpy as np

from mocaplabel.evaluation import evaluate, make_clouds
from mocaplabel.labelling import Labeller, LabellingOptions
from mocaplabel.model import LabellingRules
from tests.conftest import HELD_OUT_TRIALS, data_path, walknorm_trial


def _frames(model):
    from mocaplabel.dataset import labelled_frames

    frames, _ = labelled_frames([walknorm_trial(HELD_OUT_TRIALS[1])],
                                model.marker_model, 4)
    return frames


def test_target_hit_rate_filters_the_full_solver(small_model) -> None:
    assert len(small_model.solvers) == 1
    rates = np.nan_to_num(small_model.hit_rates[0])
    middle = float(np.median(rates))
    trusted = rates >= middle
    assert 0 < trusted.sum() < len(rates), "needs markers on both sides of the median hit rate"
    frames = _frames(small_model)
    g = evaluate(small_model, frames, occlusions=0, ghosts=2, n_frames=150, grid=True,
                 grid_occlusions=(0, 1), targets=(0.0, middle, 1.0))
    cells = {(c["occlusions"], c["target"]): c for c in g["grid"]}
    low, mid, high = (cells[(0, t)]["total"] for t in (0.0, middle, 1.0))
    assert low["assigned"] > mid["assigned"] > high["assigned"] == 0
    assert cells[(0, 1.0)]["fa"] == 0.0 and cells[(1, 1.0)]["total"]["assigned"] == 0
    # what stays at the middle target is exactly the full answer on the trusted markers
    cl = make_clouds(frames, occlusions=0, ghosts=2, n_frames=40, seed=4)
    a_all, _ = Labeller(small_model).label_frames(cl.points, cl.offsets)
    a_mid, c_mid = Labeller(small_model, LabellingOptions(rules={"min_hit_rate": middle})).label_frames(
        cl.points, cl.offsets)
    assert (a_mid[:, ~trusted] == -1).all() and (c_mid[:, ~trusted] == 0).all()
    assert np.array_equal(a_mid[:, trusted], a_all[:, trusted])


def test_label_applies_the_models_rules_like_the_batch(small_model) -> None:
    frames = _frames(small_model)
    cl = make_clouds(frames, occlusions=0, ghosts=2, n_frames=40, seed=5)
    rates = np.nan_to_num(small_model.hit_rates[0])
    strict = dataclasses.replace(small_model, rules=LabellingRules(min_confidence=float(np.median(rates))))
    labeller = Labeller(strict)
    a, c = labeller.label_frames(cl.points, cl.offsets)
    for f in range(cl.n_frames):
        one = labeller.label_frame(cl.frame(f))
        assert np.array_equal(one.assignment, a[f]) and np.allclose(one.confidence, c[f])
    assert (a[:, rates < np.median(rates)] == -1).all()


def test_eval_grid_rows_include_complete_frames_for_a_full_solver_model(small_model_path, tmp_path) -> None:
    import json

    from click.testing import CliRunner

    from apps.cli import main

    js = tmp_path / "r.json"
    res = CliRunner().invoke(main, ["eval", "--model", str(small_model_path),
                                    str(data_path("gait-walknorm", HELD_OUT_TRIALS[1])), "--frames", "100",
                                    "--step", "4", "--occlusions", "0", "--grid", "--grid-occlusions", "0,1",
                                    "--json", str(js)])
    assert res.exit_code == 0, res.output
    rep = json.loads(js.read_text())
    cells = {(c["occlusions"], c["target"]): c for c in rep["grid"]}
    assert {k for k, _ in cells} == {0, 1}
    # complete frames: labelled without a target, nothing at a target no measured hit rate reaches
    assert rep["rates"]["recall"] > 0.8 and cells[(0, 0.99999)]["recall"] == 0.0
    assert "Missed (present markers left unassigned / present)" in res.output
