"""A train job's occlusion-mining settings are checked against ``mine_occluded``'s own keywords (it lives in
mocaplabel.training.occlusion); the capture clouds (``extra``) are the trainer's, never a job param."""

from __future__ import annotations

import pytest

from workers.limits import JobParamsError, check_params


def test_known_mining_settings_pass_and_unknown_ones_are_named() -> None:
    check_params("train", {"config": {"occlusion_mining": {"rounds": 2, "max_hidden": 4}}})
    for key in ("extra", "progress", "no_such_setting"):
        with pytest.raises(JobParamsError, match=f"config.occlusion_mining.{key}"):
            check_params("train", {"config": {"occlusion_mining": {key: 1}}})
