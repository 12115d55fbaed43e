"""An upload that names no marker model: production labels it unless its capture is a full body and the
motion has a full-body model (mocaplabel.markers.choice), on real captures of several labs."""

from __future__ import annotations

import numpy as np

from mocaplabel.io import read_trial
from mocaplabel.markers.choice import choose_marker_model, points_per_frame
from mocaplabel.trial import Trial
from tests.conftest import HELD_OUT_TRIALS, data_path, walknorm_trial

SHIPPED = ("helen-hayes-15", "plug-in-gait-lower-16", "plug-in-gait-39")


def test_a_full_body_capture_goes_to_the_full_body_model_and_says_why() -> None:
    trial = walknorm_trial(HELD_OUT_TRIALS[0])  # 78 physical markers + the model's computed points
    assert points_per_frame(trial) >= 60  # computed points (PELO, LKJC...) are not counted
    name, why = choose_marker_model(trial, "helen-hayes-15", SHIPPED)
    assert name == "plug-in-gait-39"
    assert why == (f"frames hold {points_per_frame(trial):.0f} points, more than helen-hayes-15 knows "
                   "(15 markers): labelled with plug-in-gait-39 (34 markers)")
    vicon = read_trial(data_path("c3d-corpus", "sample_32__vicon_zerowire.c3d"))  # another lab, full body
    assert choose_marker_model(vicon, "helen-hayes-15", SHIPPED)[0] == "plug-in-gait-39"


def test_lower_body_captures_stay_with_production() -> None:
    """A cloud's size cannot tell Helen Hayes from Plug-in Gait lower body, nor extra wands from ghosts:
    a lab's 16-28 point captures stay with production."""
    for folder, name in (("gait-other-labs", "sample_25__analogfpscale03.c3d"),
                         ("gait-other-labs", "pyCGM2_lower_limb_CGM24_Walking01.c3d"),
                         ("gait-other-labs", "codamotion_gaitwands_19970212.c3d")):
        trial = read_trial(data_path(folder, name))
        assert 15 <= points_per_frame(trial) <= 30, name
        assert choose_marker_model(trial, "helen-hayes-15", SHIPPED) == ("helen-hayes-15", None), name


def test_production_that_is_already_the_larger_model_or_is_a_labs_own_is_kept() -> None:
    trial = walknorm_trial(HELD_OUT_TRIALS[0])
    assert choose_marker_model(trial, "plug-in-gait-39", SHIPPED) == ("plug-in-gait-39", None)
    assert choose_marker_model(trial, "my-lab-62", SHIPPED) == ("my-lab-62", None)
    assert choose_marker_model(trial, "helen-hayes-15", ("helen-hayes-15",)) == ("helen-hayes-15", None)
    empty = Trial(("*0",), np.full((5, 1, 3), np.nan), 100.0)
    assert points_per_frame(empty) == 0.0
    assert choose_marker_model(empty, "helen-hayes-15", SHIPPED) == ("helen-hayes-15", None)
