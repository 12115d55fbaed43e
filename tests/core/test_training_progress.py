"""Training reports progress that moves: the occlusion mining rounds, most of a default training's time,
advance the bar instead of holding it at 97 % for minutes."""

from __future__ import annotations

import dataclasses

from mocaplabel.markers import load_marker_model
from mocaplabel.training import TrainConfig, train
from tests.conftest import TRAIN_TRIALS, walknorm_trial


def test_the_bar_advances_through_the_mining_rounds() -> None:
    trials = [walknorm_trial(n) for n in TRAIN_TRIALS[:2]]
    config = dataclasses.replace(TrainConfig.fast(occlusion_search=True, capture_mining=False,
                                                  occlusion_mining={"rounds": 3, "n_frames": 40}), step=32)
    seen: list[tuple[float, str]] = []
    train(trials, load_marker_model("helen-hayes-15"), config, progress=lambda f, m: seen.append((f, m)))
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    mining = [f for f, m in seen if m.startswith("occlusion mining round")]
    assert mining, "each mining round is reported"
    assert all(0.45 < f <= 0.9 for f in mining) and len(set(mining)) == len(mining)
    solver = [f for f, m in seen if "classifiers selected" in m]
    assert solver and max(solver) <= 0.45, "the full solver's part of the bar ends where mining starts"
