"""The report page says why coverage is low, with the core's own sentences (mocaplabel.coverage)."""

from __future__ import annotations

import numpy as np

from mocaplabel.io import read_trial
from mocaplabel.markers import load_marker_model
from services.api.report import build_report, render_html
from tests.conftest import HELD_OUT_TRIALS, data_path


def test_report_page_lists_the_explanation() -> None:
    from mocaplabel.coverage import explain_coverage

    trial = read_trial(data_path("gait-walknorm", HELD_OUT_TRIALS[0]))
    mm = load_marker_model("helen-hayes-15")
    assignment = np.full((trial.n_frames, mm.n), -1)  # nothing labelled, as the raw export gets
    why = explain_coverage(trial, mm, assignment)
    assert why and "frames hold" in why[1]
    report = {**build_report(list(mm.markers), assignment, np.zeros(assignment.shape), trial.rate),
              "explanation": why}
    page = render_html(report, {"coverage": "<svg/>", "confidence": "<svg/>"}, {})
    assert '<ul id="explanation">' in page and page.count("<li>") == len(why)
    assert render_html({**report, "explanation": []}, {"coverage": "", "confidence": ""}, {}).count(
        'id="explanation"') == 0
