"""LabellingOptions are resolved against the model and checked once, when the Labeller is built; the
result has one JSON form. On the session's small full-solver model (a real fitted model that cannot adapt:
the shipped models adapt, so they cannot show the refusals)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from mocaplabel import model_io
from mocaplabel.labelling import (
    NODE_BUDGET,
    Labeller,
    LabellingOptions,
    OptionsError,
    TrialLabels,
    UnsupportedOptionError,
)
from mocaplabel.subject import SubjectPrior
from tests.conftest import HELD_OUT_TRIALS, data_path, walknorm_trial


@pytest.fixture(scope="module")
def model(small_model_path):
    return model_io.load(small_model_path)


def _adaptable(model):
    """The model with the occlusion search on and a (flat) subject prior: one that can adapt."""
    p = len(model.solvers[0].kinds_)
    prior = SubjectPrior(np.zeros(p), np.ones(p), np.zeros((p, 1)), np.ones(p), 0.3)
    return dataclasses.replace(model, rules=dataclasses.replace(model.rules, occlusion_search=True),
                               subject_prior=prior)


@pytest.mark.parametrize(("options", "error", "message"), [
    (LabellingOptions(rules={"min_hit_rat": 0.9}), OptionsError, "unknown labelling rule.*min_hit_rat"),
    (LabellingOptions(rules={"adapt_subject": True}), OptionsError, "use the adapt_subject option"),
    (LabellingOptions(rules={"max_hidden": "5", "occlusion_search": True}), OptionsError,
     "option max_hidden"),
    (LabellingOptions(rules={"min_margin": 0.05}), OptionsError, "only in the occlusion search"),
    (LabellingOptions(rules={"occlusion_search": True, "verify_markers": True}), UnsupportedOptionError,
     "fitted verifier"),
    (LabellingOptions(adapt_subject=True), UnsupportedOptionError, "not an occlusion-search model"),
    (LabellingOptions(gate=20.0), OptionsError, "temporal consolidation, which is off"),
    (LabellingOptions(temporal=True, tracklets="sideways"), OptionsError, "tracklets must be one of"),
    (LabellingOptions(temporal=True, gate=float("nan")), OptionsError, "gate must be a positive"),
    (LabellingOptions(node_budget=0), OptionsError, "node_budget must be a positive"),
    (LabellingOptions(node_budget=True), OptionsError, "node_budget must be a positive"),
])
def test_bad_options_are_refused_when_the_labeller_is_built(model, options, error, message) -> None:
    with pytest.raises(error, match=message):
        Labeller(model, options)


def test_defaults_are_decided_once(model) -> None:
    """One node budget for every strategy; subject adaptation on exactly when the model can adapt, and
    an explicit off is kept; the model's own rules unless overridden."""
    plain = Labeller(model)
    assert plain.settings.node_budget == NODE_BUDGET and not plain.adapts
    assert plain.rules == model.rules
    adaptable = _adaptable(model)
    assert Labeller(adaptable).adapts and Labeller(adaptable).rules.adapt_subject
    assert not Labeller(adaptable, LabellingOptions(adapt_subject=False)).adapts
    with pytest.raises(UnsupportedOptionError, match="no fitted subject prior"):
        Labeller(dataclasses.replace(adaptable, subject_prior=None), LabellingOptions(adapt_subject=True))
    strict = Labeller(model, LabellingOptions(rules={"min_hit_rate": 0.99}))
    assert strict.rules.min_hit_rate == 0.99 and model.rules.min_hit_rate == 0.0  # the model is untouched
    assert LabellingOptions.with_rules(strict.rules).rules["min_hit_rate"] == 0.99
    assert hash(LabellingOptions(rules={"a": 1})) == hash(LabellingOptions(rules={"a": 1}))


def test_one_json_form(model) -> None:
    """A labelled anonymous capture: the trial JSON (the CLI's --json, the stored report) and the frame
    JSON (REST) say the same as the arrays."""
    from mocaplabel.trial import Trial

    src = walknorm_trial(HELD_OUT_TRIALS[0])
    pts, _ = model.marker_model.extract(src)
    pts = pts[:30, np.random.default_rng(2).permutation(15)]
    trial = Trial(tuple(f"*{k}" for k in range(15)), pts, src.rate, "mm", src.vertical_axis, None,
                  {"vertical_sign": src.meta.get("vertical_sign", 1)})
    labels = Labeller(model, LabellingOptions(temporal=True)).label_trial(trial)
    assert isinstance(labels, TrialLabels) and labels.rate == src.rate
    doc = json.loads(json.dumps(labels.to_json()))
    assert doc["markers"] == list(model.markers) and doc["n_frames"] == 30 and doc["rate"] == src.rate
    assert np.array_equal(doc["assignment"], labels.assignment)
    assert set(doc["coverage"]) == set(model.markers) and doc["temporal"]["tracklets"] == "channels"
    assert np.array_equal(doc["temporal_filled"], labels.temporal.astype(int))
    assert doc["coverage"]["LASI"] == round(float(labels.coverage[0]), 4) > 0.9
    frame = labels.frame(0)
    js = frame.to_json(model.markers)
    assert js["assignment"] == frame.assignment.tolist()
    assert js["labels"]["LASI"] == (frame.assignment[0] if frame.assignment[0] >= 0 else None)
    per_candidate = frame.marker_of_candidates(15)
    for mk, c in enumerate(frame.assignment):
        if c >= 0:
            assert per_candidate[c] == mk
    with pytest.raises(ValueError, match="past its cloud"):
        frame.marker_of_candidates(int(frame.assignment.max()))


def test_cli_refuses_contradictory_options_in_one_line(tmp_path, small_model_path) -> None:
    from apps.cli import main

    res = CliRunner().invoke(main, ["label", str(data_path("gait-walknorm", HELD_OUT_TRIALS[0])), "--model",
                                    str(small_model_path), "-o", str(tmp_path / "o.c3d"), "--gate", "30"])
    assert res.exit_code == 2 and "temporal consolidation, which is off" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    res = CliRunner().invoke(main, ["label", str(data_path("gait-walknorm", HELD_OUT_TRIALS[0])), "--model",
                                    str(small_model_path), "-o", str(tmp_path / "o.c3d"), "--adapt-subject"])
    assert res.exit_code == 2 and "cannot adapt" in res.output
