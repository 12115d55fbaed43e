"""Job-queue benchmarks on the real services (PostgreSQL, Redis, ``celery worker`` processes).

    python benchmarks/bench_workers.py label --trials 8 --concurrency 1 2
    python benchmarks/bench_workers.py mine --concurrency 1 2

``label``: walkNorm trials of subjects the model did not see, labelled through the queue; reports trials
per minute for each worker concurrency (after a warm-up job per worker process, so numba compilation is
not counted). ``mine``: wall time of one GA mining job whose candidate evaluations fan out to 1 or 2
evaluation processes. Results go to ``artifacts/bench_workers.json`` and are printed as a table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.support.worker_process import ServiceStack, WorkerProcess  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "gait-walknorm"
TRAIN = ["walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d", "walkNorm_NP1003a09.c3d"]


def fast_model() -> bytes:
    from mocaplabel import model_io, training
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    trials = [read_trial(DATA / f) for f in TRAIN]
    return model_io.dumps(
        training.train(trials, load_marker_model("helen-hayes-15"), training.TrainConfig.fast())
    )


def shipped_or_fast_model() -> tuple[bytes, str]:
    from models_store.default import default_model_files

    files = default_model_files("gait")
    if files is not None:
        return files[0].read_bytes(), "shipped gait model " + files[0].name
    return fast_model(), "TrainConfig.fast() on " + ", ".join(TRAIN)


def anonymous_captures(paths: list[Path], folder: Path) -> list[Path]:
    """Unlabelled Helen Hayes captures (what a clinic uploads): each trial's 15 markers, shuffled, ``*k``."""
    import numpy as np

    from mocaplabel.io import read_trial, write_labelled_c3d
    from mocaplabel.markers import load_marker_model

    mm = load_marker_model("helen-hayes-15")
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i, p in enumerate(paths):
        src = read_trial(p)
        points, vertical = mm.extract(src)
        shuffled = points[:, np.random.default_rng(i).permutation(points.shape[1])]
        out.append(
            write_labelled_c3d(
                folder / f"anon-{p.stem}.c3d",
                marker_names=[],
                labelled=np.zeros((len(points), 0, 3)),
                extra=shuffled,
                rate=src.rate,
                vertical_axis=vertical,
            )
        )
    return out


def held_out_trials() -> list[Path]:
    seen = {f.split("_")[1][:6] for f in TRAIN}
    return [p for p in sorted(DATA.glob("*.c3d")) if p.name.split("_")[1][:6] not in seen]


def bench_label(n_trials: int, concurrencies: list[int], model: bytes, model_name: str) -> list[dict]:
    import statistics

    from workers.submit import submit_label_trial

    files = anonymous_captures(held_out_trials()[: min(n_trials, 12)], ROOT / "artifacts" / "bench-captures")
    rows = []
    for conc in concurrencies:
        with ServiceStack() as stack:
            stack.store.models.register("gait", model, marker_model="helen-hayes-15", alias="production")
            with WorkerProcess(stack.env, "label", concurrency=conc, log_dir=ROOT / "artifacts") as worker:

                def run(paths: list[Path]) -> tuple[float, list]:
                    t0 = time.perf_counter()
                    jobs = []
                    for p in paths:
                        trial = stack.store.trials.create("gait", p.name, p.read_bytes())
                        jobs.append(submit_label_trial(stack.store, trial.id, app=stack.app))
                    done = []
                    for job in jobs:
                        done.append(stack.wait(job.id, timeout=900, poll=0.01))
                        if done[-1].status != "succeeded":
                            raise SystemExit(f"job failed: {done[-1].error}\n{worker.log_tail()}")
                    return time.perf_counter() - t0, done

                run(files[:conc])  # warm-up: every pool process compiles its numba kernels once
                batch = [files[i % len(files)] for i in range(n_trials)]
                wall, done = run(batch)
                per_job = statistics.median((j.finished - j.started).total_seconds() for j in done)
                # the workers' own span, from the first job picked up to the last one finished (the
                # producer inserting uploads one by one is not the workers' throughput)
                span = (max(j.finished for j in done) - min(j.started for j in done)).total_seconds()
                frames = sum(j.result["n_frames"] for j in done)
                coverage = statistics.mean(j.result["coverage"] for j in done)
        rows.append(
            {
                "concurrency": conc,
                "trials": n_trials,
                "wall_s": round(wall, 2),
                "trials_per_min": round(60.0 * n_trials / wall, 1),
                "worker_span_s": round(span, 2),
                "worker_trials_per_min": round(60.0 * n_trials / span, 1),
                "frames": frames,
                "median_job_s": round(per_job, 2),
                "mean_coverage": round(coverage, 4),
                "model": model_name,
                "load_avg_1min": round(os.getloadavg()[0], 2),
            }
        )
        print(
            f"label: concurrency {conc}: {n_trials} trials in {wall:.1f} s "
            f"= {rows[-1]['trials_per_min']}/min end to end, "
            f"{rows[-1]['worker_trials_per_min']}/min by the workers",
            flush=True,
        )
    return rows


def bench_mine(concurrencies: list[int], params: dict, model: bytes) -> list[dict]:
    from workers.submit import submit_job

    rows = []
    for conc in concurrencies:
        with (
            ServiceStack() as stack,
            WorkerProcess(stack.env, "train", concurrency=1, log_dir=ROOT / "artifacts") as orchestrator,
            WorkerProcess(stack.env, "label", concurrency=conc, log_dir=ROOT / "artifacts") as evaluators,
        ):
            stack.store.models.register("gait", model, marker_model="helen-hayes-15", alias="production")
            warm = submit_job(stack.store, "mine", {**params, "generations": 1}, motion="gait", app=stack.app)
            stack.wait(warm.id, timeout=1800)
            t0 = time.perf_counter()
            job = submit_job(stack.store, "mine", params, motion="gait", app=stack.app)
            done = stack.wait(job.id, timeout=3600)
            wall = time.perf_counter() - t0
            if done.status != "succeeded":
                raise SystemExit(
                    f"mining failed: {done.error}\n{orchestrator.log_tail()}\n{evaluators.log_tail()}"
                )
        rows.append(
            {
                "concurrency": conc,
                "wall_s": round(wall, 2),
                "generations": params.get("generations"),
                "evaluations": done.result.get("evaluations"),
                "ensemble": done.result.get("ensemble", []),
                "history": done.result.get("history", []),
                "load_avg_1min": round(os.getloadavg()[0], 2),
            }
        )
        print(f"mine: {conc} evaluation process(es): {wall:.1f} s", flush=True)
    if len(rows) >= 2:
        rows[-1]["speedup_vs_1"] = round(rows[0]["wall_s"] / rows[-1]["wall_s"], 2)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=["label", "mine"])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--concurrency", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--generations", type=int, default=4)
    ap.add_argument("--population", type=int, default=12)
    ap.add_argument("--files", type=int, default=6, help="walkNorm trials mined on (by name order)")
    ap.add_argument("--frames", type=int, default=1000, help="held-out clouds per candidate evaluation")
    args = ap.parse_args()
    out = ROOT / "artifacts" / "bench_workers.json"
    out.parent.mkdir(exist_ok=True)
    results = json.loads(out.read_text()) if out.exists() else {}
    if args.part == "label":
        results["label"] = bench_label(args.trials, args.concurrency, *shipped_or_fast_model())
    else:
        files = [f"gait-walknorm/{p.name}" for p in sorted(DATA.glob("*.c3d"))[: args.files]]
        params = {
            "files": files,
            "step": 8,
            "settings": {"n_frames": args.frames},
            "generations": args.generations,
            "population": args.population,
            "seed": 0,
        }
        results["mine"] = bench_mine(args.concurrency, params, fast_model())
    out.write_text(json.dumps(results, indent=2))
    print(json.dumps(results[args.part], indent=2))


if __name__ == "__main__":
    main()
