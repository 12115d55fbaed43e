"""What is measured is what ships: ``mocaplabel eval`` and the benchmarks label through the same Labeller
methods as production (the CLI ``label``, REST, jobs and gRPC), watched by a spy on those methods."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mocaplabel.labelling import Labeller, LabellingOptions
from tests.conftest import HELD_OUT_TRIALS, data_path, walknorm_trial

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def calls(monkeypatch) -> list[str]:
    """Names of the Labeller methods called (in order), each still doing its real work."""
    seen: list[str] = []
    for name in ("label_frames", "label_sequence", "label_frame", "label_trial"):
        real = getattr(Labeller, name)

        def spy(self, *args, _real=real, _name=name, **kw):
            seen.append(_name)
            return _real(self, *args, **kw)

        monkeypatch.setattr(Labeller, name, spy)
    return seen


def _bench(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _anonymous(tmp_path: Path, frames: int = 40) -> Path:
    from mocaplabel.io import write_labelled_c3d
    from mocaplabel.markers import load_marker_model

    src = walknorm_trial(HELD_OUT_TRIALS[0])
    pts, _ = load_marker_model("helen-hayes-15").extract(src)
    pts = pts[:frames, np.random.default_rng(0).permutation(15)]
    path = tmp_path / "anon.c3d"
    write_labelled_c3d(path, marker_names=[], labelled=np.zeros((frames, 0, 3)), extra=pts, rate=src.rate,
                       source=None, vertical_axis=src.vertical_axis)
    return path


def test_production_and_eval_call_the_same_methods(small_model, small_model_path, tmp_path, calls) -> None:
    from apps.cli import main
    from mocaplabel.evaluation import evaluate, label_trials

    res = CliRunner().invoke(main, ["label", str(_anonymous(tmp_path)), "--model", str(small_model_path),
                                    "-o", str(tmp_path / "out.c3d")])
    assert res.exit_code == 0, res.output
    assert calls[:2] == ["label_trial", "label_sequence"] and "label_frames" in calls  # CLI label, jobs
    calls.clear()
    Labeller(small_model).label_frame(np.random.default_rng(1).uniform(-500, 500, (15, 3)))
    assert calls == ["label_frame", "label_frames"]  # REST /v1/label and gRPC: a frame is a batch of one
    calls.clear()
    trial = walknorm_trial(HELD_OUT_TRIALS[0])
    res = CliRunner().invoke(main, ["eval", str(data_path("gait-walknorm", HELD_OUT_TRIALS[0])), "--model",
                                    str(small_model_path), "--frames", "30", "--step", "10"])
    assert res.exit_code == 0, res.output
    assert set(calls) == {"label_frames"}  # `mocaplabel eval`: frames on their own, production's method
    calls.clear()
    evaluate(small_model, _frames(small_model, trial), n_frames=20)  # the Python API of eval
    assert set(calls) == {"label_frames"}
    calls.clear()
    label_trials(Labeller(small_model), [trial], first=20)  # `eval --adapt-subject`: trials as uploads
    assert calls == ["label_sequence", *["label_frames"] * (len(calls) - 1)] and len(calls) > 1


def _frames(model, trial) -> np.ndarray:
    from mocaplabel.dataset import labelled_frames

    return labelled_frames([trial], model.marker_model, 10)[0]


def test_benchmarks_call_the_production_methods(small_model, calls) -> None:
    from mocaplabel.evaluation import make_clouds

    frames = _frames(small_model, walknorm_trial(HELD_OUT_TRIALS[0]))
    clouds = make_clouds(frames, occlusions=0, ghosts=2, n_frames=10)
    batch, one = _bench("bench_labeller").calls(small_model)
    assert batch.__func__ is Labeller.label_frames and one.__func__ is Labeller.label_frame
    batch, one, budget = _bench("bench_occluded_speed").labelling_calls(small_model)
    assert batch.__func__ is Labeller.label_frames and one.__func__ is Labeller.label_frame
    assert budget == Labeller(small_model).settings.node_budget
    a, _ = _bench("bench_verify").label_frames(small_model, small_model.rules, clouds)
    assert calls == ["label_frames"]
    want, _ = Labeller(small_model, LabellingOptions(adapt_subject=False)).label_frames(clouds.points,
                                                                                      clouds.offsets)
    np.testing.assert_array_equal(a, want)
    calls.clear()
    cl = [clouds.frame(f) for f in range(clouds.n_frames)]
    _bench("bench_rpc").local_labels(small_model, cl, 2)
    assert calls[:2] == ["label_trial", "label_sequence"]
