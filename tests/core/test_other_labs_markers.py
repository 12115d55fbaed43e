"""Helen Hayes markers in other labs' files (gait-other-labs): aliases, and models trained before them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from mocaplabel import model_io
from mocaplabel.errors import MarkerModelError
from mocaplabel.io import read_trial
from mocaplabel.markers import load_marker_model, with_builtin_aliases
from tests.conftest import data_path

SHIPPED = Path(__file__).resolve().parents[2] / "mocaplabel" / "data" / "gait-helen-hayes-15.model"


def test_fibula_wand_is_the_shank_marker_and_old_models_learn_the_alias() -> None:
    trial = read_trial(data_path("gait-other-labs", "sample_25__analogfpscale03.c3d"))
    pts, vertical = load_marker_model("helen-hayes-15").extract(trial)  # LFIB/RFIB, SACR from the PSIS
    assert vertical == 2 and np.isfinite(pts).all(axis=(1, 2)).mean() > 0.9
    # the shipped model was trained before the alias existed; its own marker model gains it at load
    model = model_io.load(SHIPPED)
    assert "LFIB" in model.marker_model.aliases["LTIB"]
    got, _ = model.marker_model.extract(trial)
    assert np.array_equal(np.isnan(got), np.isnan(pts)) and np.allclose(got[np.isfinite(got)],
                                                                       pts[np.isfinite(pts)])


def test_alias_merge_leaves_other_marker_models_alone() -> None:
    hh = load_marker_model("helen-hayes-15")
    custom = dataclasses.replace(hh, name="my-lab-15", aliases={})
    assert with_builtin_aliases(custom) is custom
    old = dataclasses.replace(hh, aliases={"LASI": ("MY_LASI",)})
    merged = with_builtin_aliases(old)
    assert merged.aliases["LASI"][0] == "MY_LASI" and "L.ASIS" in merged.aliases["LASI"]
    assert merged.derived == old.derived and merged.vertical == old.vertical


def test_files_without_helen_hayes_markers_are_refused_by_name() -> None:
    hh = load_marker_model("helen-hayes-15")
    for name, missing in (("codamotion_gaitwands_19970212.c3d", "LTHI, RTHI, LTIB, RTIB"),  # ant/post wands
                          ("sample_23__Vicon_analysis.c3d", "LHEE, RHEE")):  # no heel markers at all
        with pytest.raises(MarkerModelError, match=missing):
            hh.extract(read_trial(data_path("gait-other-labs", name)))
