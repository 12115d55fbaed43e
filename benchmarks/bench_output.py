"""Output benchmarks: what writing the labelled C3D/TRC costs, and a session labelled by the command line.

    python benchmarks/bench_output.py writers --trials 4
    python benchmarks/bench_output.py session --trials 6

``writers``: for the bundled sample and walkNorm trials (their 15 Helen Hayes markers as labelled
channels, the rest of the file kept), the median over 3 runs of writing the C3D (with confidence) and
the TRC, and of opening the C3D in py-c3d and kineticstoolkit and the TRC in OpenSim. ``session``:
``mocaplabel label FOLDER -o OUT`` with the shipped gait model on anonymous walkNorm trials (one process,
numba compilation included, as a user runs it): wall time, seconds per trial, and the table it prints.
Results go to ``artifacts/bench_output.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DATA = ROOT.parent / "shared" / "data" / "gait-walknorm"
HH15 = "LASI RASI SACR LTHI RTHI LKNE RKNE LTIB RTIB LANK RANK LHEE RHEE LTOE RTOE".split()  # noqa: SIM905


def _median(fn, runs: int = 3) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _walknorm(n: int) -> list[Path]:
    return sorted(DATA.glob("walkNorm_*.c3d"))[-n:]


def _measure(src: Path, tmp: Path) -> dict:
    import c3d
    import kineticstoolkit as ktk
    import numpy as np
    import opensim

    from mocaplabel.io import read_trial, write_labelled

    trial = read_trial(src)
    idx = [trial.labels.index(m) for m in HH15] if HH15[0] in trial.labels else list(range(15))
    pts = trial.points[:, idx]
    conf = np.full(pts.shape[:2], 0.8)
    kw = {"marker_names": HH15, "labelled": pts, "extra": np.delete(trial.points, idx, axis=1),
          "rate": trial.rate, "vertical_axis": trial.vertical_axis}
    out_c3d, out_trc = tmp / "o.c3d", tmp / "o.trc"

    def pyc3d_read() -> None:
        with out_c3d.open("rb") as fh, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for _ in c3d.Reader(fh).read_frames():
                pass

    def ktk_read() -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ktk.read_c3d(str(out_c3d))

    return {
        "trial": src.name, "frames": trial.n_frames, "channels": trial.points.shape[1],
        "write_c3d_s": _median(lambda: write_labelled(out_c3d, source=src, confidence=conf, **kw)),
        "write_trc_s": _median(lambda: write_labelled(out_trc, **kw)),
        "py-c3d_read_s": _median(pyc3d_read),
        "kineticstoolkit_read_s": _median(ktk_read),
        "opensim_read_s": _median(lambda: opensim.TimeSeriesTableVec3(str(out_trc))),
    }


def writers(n: int) -> list[dict]:
    from services.api.demo import DEFAULT_SAMPLE

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for src in [DEFAULT_SAMPLE, *_walknorm(n)]:
            rows.append(_measure(src, Path(tmp)))
            print(json.dumps(rows[-1]))
    return rows


def session(n: int) -> dict:
    from mocaplabel.io import read_trial, write_labelled

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "session"
        folder.mkdir()
        for src in _walknorm(n):
            trial = read_trial(src)
            pts = trial.points[:, [trial.labels.index(m) for m in HH15]]
            write_labelled(folder / src.name, marker_names=[], labelled=pts[:, :0], extra=pts,
                           rate=trial.rate, source=src, vertical_axis=trial.vertical_axis)
        model = ROOT / "mocaplabel" / "data" / "gait-helen-hayes-15.model"
        cmd = [sys.executable, "-m", "apps.cli", "label", str(folder), "--model", str(model), "-o",
               str(Path(tmp) / "out")]
        t0 = time.perf_counter()
        res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    print(res.stdout)
    if res.returncode != 0:
        print(res.stderr[-2000:], file=sys.stderr)
    return {"trials": n, "wall_s": wall, "s_per_trial": wall / n, "exit": res.returncode,
            "table": res.stdout.splitlines()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["writers", "session"])
    ap.add_argument("--trials", type=int, default=4)
    args = ap.parse_args()
    result = writers(args.trials) if args.what == "writers" else session(args.trials)
    out = ROOT / "artifacts" / "bench_output.json"
    out.parent.mkdir(exist_ok=True)
    doc = json.loads(out.read_text()) if out.exists() else {}
    doc[args.what] = result
    out.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
