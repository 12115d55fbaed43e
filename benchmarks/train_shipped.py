"""Train the shipped gait models the way a user does, and measure them before they ship.

Each shipped model is ``mocaplabel train FILES --markers M`` with no other flag (the defaults: occlusion
search, capture mining, the subject prior, adaptation on), on the walkNorm trials of every subject but
the six test subjects below; then ``mocaplabel eval --adapt-subject`` on the test subjects' nine trials
(4 hidden + 2 ghosts, and clean) gives the figures its lineage carries. A model by body part
(``plug-in-gait-39``: what a full-body capture is labelled with) is measured as such captures come, by
``bench_captures.py --answers trajectories`` on the same trials: every physical marker in the cloud.
The model and its lineage JSON are written to ``mocaplabel/data/gait-<marker model>.model`` /
``.json``, which a fresh store installs (``models_store/default.py``).

    python benchmarks/train_shipped.py helen-hayes-15 plug-in-gait-lower-16 plug-in-gait-39 [--model-dir DIR]

``--model-dir`` takes already trained ``<marker model>.model`` files from DIR instead of training (the
same command line, run earlier); the lineage is the model file's own (trials, config) either way.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# the six walkNorm test subjects every shipped figure is measured on (never trained on)
TEST_SUBJECTS = ("NP1001", "NP1005", "NP1006", "NP1009", "NP1010", "NP1013")


def _cli(*args: str) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, "-m", "apps.cli", *args], check=True, env=env, cwd=ROOT)


def split(data: Path) -> tuple[list[Path], list[Path]]:
    trials = sorted((data / "gait-walknorm").glob("walkNorm_*.c3d"))
    test = [t for t in trials if t.name.split("_")[1][:6] in TEST_SUBJECTS]
    return [t for t in trials if t not in test], test


def measure(model: Path, test: list[Path], occlusions: int, ghosts: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "eval.json"
        _cli("eval", *map(str, test), "--model", str(model), "--adapt-subject",
             "--occlusions", str(occlusions), "--ghosts", str(ghosts), "--json", str(out))
        t = json.loads(out.read_text())["total"]
    return {"fa": t["wrong"] / max(t["assigned"], 1), "fo": t["false_occlusions"] / max(t["unassigned"], 1),
            "labelled_of_present": t["correct"] / max(t["present"], 1), "labels": t["assigned"]}


def measure_capture(model: Path, test: list[Path]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "captures.jsonl"
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        trials = [a for t in test for a in ("--trial", t.name)]
        bench = str(ROOT / "benchmarks" / "bench_captures.py")
        subprocess.run([sys.executable, bench, "--model", str(model), "--answers", "trajectories", *trials,
                        "--json", str(out)], check=True, env=env, cwd=ROOT)
        row = json.loads(out.read_text().splitlines()[-1])
    w = row["whole_trial_trajectories"]
    parts = row.get("parts", {}).get("whole_trial_trajectories", {})
    return {"fa": w["fa"], "fo": w["fo"], "labelled_of_present": w["recall"], "labels": w["assigned"],
            "parts": {k.split(".")[-1]: {"fa": v["fa"], "fo": v["fo"], "labelled_of_present": v["recall"]}
                      for k, v in parts.items()}}


def main() -> None:
    from models_store.default import lineage_from_model

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("marker_models", nargs="+")
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--model-dir", type=Path, help="take <marker model>.model from here instead of training")
    ap.add_argument("--out", type=Path, default=ROOT / "mocaplabel" / "data")
    args = ap.parse_args()
    train, test = split(args.data)
    for mm in args.marker_models:
        with tempfile.TemporaryDirectory() as tmp:
            model = (args.model_dir / f"{mm}.model") if args.model_dir else Path(tmp) / f"{mm}.model"
            if not args.model_dir:
                t = time.time()
                _cli("train", *map(str, train), "--markers", mm, "-o", str(model), "--no-register")
                print(f"{mm}: trained in {time.time() - t:.0f} s")
            data = model.read_bytes()
            lineage = lineage_from_model(data)
            lineage["params"]["training"]["test_subjects"] = list(TEST_SUBJECTS)
            if json.loads(data).get("payload", {}).get("parts"):
                lineage["metrics"] = {
                    "measured_by": f"benchmarks/train_shipped.py {mm}: bench_captures.py --answers "
                                   f"trajectories on the {len(test)} walkNorm trials of the test subjects",
                    "held_out_subjects": list(TEST_SUBJECTS),
                    "full_capture_four_hidden_two_ghosts": measure_capture(model, test),
                }
            else:
                lineage["metrics"] = {
                    "measured_by": f"benchmarks/train_shipped.py {mm}: mocaplabel eval --adapt-subject on "
                                   f"the {len(test)} walkNorm trials of the test subjects",
                    "held_out_subjects": list(TEST_SUBJECTS),
                    "four_hidden_two_ghosts": measure(model, test, 4, 2),
                    "clean": measure(model, test, 0, 0),
                }
            print(mm, json.dumps(lineage["metrics"]))
            (args.out / f"gait-{mm}.model").write_bytes(data)
            (args.out / f"gait-{mm}.json").write_text(json.dumps(lineage, indent=1) + "\n")


if __name__ == "__main__":
    main()
