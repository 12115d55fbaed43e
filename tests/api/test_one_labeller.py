"""One labelling path: the same anonymous trial through every entry point gives the same labels.

A held-out walkNorm trial as ``mocaplabel eval``'s per-trial protocol corrupts it (4 markers hidden and 2
ghosts per frame, :func:`mocaplabel.evaluation.trial_clouds`) is written as an anonymous C3D, then
labelled with one occlusion-search model (with a subject prior, so "off" must be said) and the same
options by: the CLI (``mocaplabel label``), a Celery job over REST (real HTTP, PostgreSQL, Redis and a
worker process), a gRPC stream (a real server process) and the eval protocol itself. Every path must
give every marker of every frame the same candidate. With subject adaptation on, the three trial-level
paths (CLI, REST job, eval) must agree too; a stream adapts causally, so it is not one of them.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tests.conftest import HELD_OUT_TRIALS, data_path
from tests.support.api_stack import ApiStack

pytestmark = pytest.mark.services

FRAMES = 120
MOTION = "gait"


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """(model bytes, model, labelled source trial, the eval protocol's clouds, anonymous C3D path)."""
    from mocaplabel import model_io
    from mocaplabel.evaluation import trial_clouds
    from mocaplabel.io import read_trial, write_labelled_c3d
    from models_store.default import default_model_files

    blob = default_model_files("gait", "helen-hayes-15")[0].read_bytes()  # the shipped model: it adapts
    model = model_io.loads(blob)
    assert model.subject_prior is not None and model.rules.occlusion_search
    trial = read_trial(data_path("gait-walknorm", HELD_OUT_TRIALS[1]))
    clouds = trial_clouds(trial, model.marker_model, 0, occlusions=4, ghosts=2, first=FRAMES)
    width = int(np.diff(clouds.offsets).max())
    points = np.full((clouds.n_frames, width, 3), np.nan)
    for f in range(clouds.n_frames):  # candidate k of a frame is channel k: indices agree everywhere
        points[f, : clouds.offsets[f + 1] - clouds.offsets[f]] = clouds.frame(f)
    root = tmp_path_factory.mktemp("one-labeller")
    anon = root / "anon.c3d"
    write_labelled_c3d(anon, marker_names=[], labelled=np.zeros((clouds.n_frames, 0, 3)), extra=points,
                       rate=trial.rate, source=None, vertical_axis=2)
    return blob, model, trial, clouds, anon


def _cli(model_blob: bytes, anon: Path, tmp: Path, *flags: str) -> np.ndarray:
    from apps.cli import main

    path, out, js = tmp / "m.model", tmp / "out.c3d", tmp / "out.json"
    path.write_bytes(model_blob)
    res = CliRunner().invoke(main, ["label", str(anon), "--model", str(path), "-o", str(out),
                                    "--json", str(js), *flags])
    assert res.exit_code == 0, res.output
    return np.array(json.loads(js.read_text())["assignment"])


def _eval(model, trial, adapt: bool) -> np.ndarray:
    from mocaplabel.evaluation import label_trials
    from mocaplabel.labelling import Labeller, LabellingOptions

    done = label_trials(Labeller(model, LabellingOptions(adapt_subject=adapt)), [trial], occlusions=4,
                        ghosts=2, first=FRAMES)
    return done[0][1]


def _stream(model_blob: bytes, anon: Path, tmp: Path) -> np.ndarray:
    from mocaplabel.io import read_trial
    from services.rpc.client import Labeller
    from services.rpc.process import ServerProcess

    root = tmp / "models"
    (root / MOTION).mkdir(parents=True)
    (root / MOTION / "1.model").write_bytes(model_blob)
    (root / MOTION / "production").write_text("1")
    capture = read_trial(anon)  # what a client streaming this capture sends: each frame's points
    clouds = [capture.points[t][np.isfinite(capture.points[t]).all(axis=1)] for t in range(capture.n_frames)]
    with ServerProcess(["--models-dir", str(root), "--poll-interval", "0.2"], start_timeout=900) as srv, \
            Labeller(srv.target, api_key=srv.key) as client:
        # off must be said: unset, a stream adapts whenever the model can (this one can)
        results = list(client.stream(clouds, MOTION, vertical_axis=capture.vertical_axis,
                                     adapt_subject=False))
    assert [r.frame_index for r in results] == list(range(len(clouds)))
    return np.stack([np.asarray(r.marker_candidate) for r in results])


def _rest(stack: ApiStack, anon: Path, version: int, adapt: bool) -> np.ndarray:
    with anon.open("rb") as fh:
        r = stack.client.post("/v1/trials", files={"file": (anon.name, fh)},
                              data={"motion": MOTION, "model_version": str(version),
                                    "adapt_subject": "true" if adapt else "false"})
    assert r.status_code == 202, r.text
    job = stack.wait(r.headers["Location"], timeout=1500)  # a shared, loaded machine: be patient
    assert job["status"] == "succeeded", f"{job}\n{stack.log('worker')}"
    trial_id = job["result"]["trial_id"]
    assert ("subject_adaptation" in job["result"]) == adapt
    return np.array(stack.store.trials.get(trial_id).report["assignment"])


def test_every_entry_point_gives_the_same_labels(setup, tmp_path) -> None:
    if shutil.which("redis-cli") is None:
        pytest.skip("redis not installed")
    blob, model, trial, clouds, anon = setup
    (tmp_path / "stack").mkdir()
    with ApiStack(tmp_path / "stack") as stack:
        version = stack.store.models.register(MOTION, blob, marker_model="helen-hayes-15").version
        rest = _rest(stack, anon, version, adapt=False)
        rest_adapted = _rest(stack, anon, version, adapt=True)
    cli = _cli(blob, anon, tmp_path, "--no-adapt-subject")
    evaluated = _eval(model, trial, adapt=False)
    streamed = _stream(blob, anon, tmp_path)
    assert cli.shape == (clouds.n_frames, model.marker_model.n)
    for name, got in (("REST job", rest), ("gRPC stream", streamed), ("eval", evaluated)):
        np.testing.assert_array_equal(got, cli, err_msg=f"{name} differs from the CLI")
    # the labelling is real: this unmined model at 4 hidden + 2 ghosts finds about half the present markers
    # and is right in ~94 % of what it assigns (measured 645 of 688, of 1320 present)
    correct = (cli >= 0) & (cli == clouds.truth)
    assert correct.sum() >= 0.4 * (clouds.truth >= 0).sum() and correct.sum() >= 0.9 * (cli >= 0).sum()
    # adapted to the subject (the model can, so it is what a caller gets unless it says otherwise)
    cli_adapted = _cli(blob, anon, tmp_path)
    np.testing.assert_array_equal(rest_adapted, cli_adapted)
    np.testing.assert_array_equal(_eval(model, trial, adapt=True), cli_adapted)
    assert not np.array_equal(cli_adapted, cli)  # adaptation changed something: the two runs differ
