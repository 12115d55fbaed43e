"""The one C3D header reader on the c3d-corpus: what it costs per file and how it agrees with ezc3d.

    python benchmarks/bench_c3d_header.py [--repeat 20] [--ezc3d]

Timing: ``read_c3d_header`` over every corpus file, ``--repeat`` passes, median per file (a file's first
512 bytes and one byte of its parameter block, so the page cache serves every pass after the first).
``--ezc3d``: also compare points, first/last frame and rate with ezc3d's header, one child process per
file with a 10 s limit (some corpus files hang or crash ezc3d), and list where they differ.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocaplabel.io import read_c3d_header  # noqa: E402
from tests.conftest import DATA  # noqa: E402

_EZC3D = (
    "import json, sys, ezc3d; h = ezc3d.c3d(sys.argv[1])['header']['points'];"
    "print(json.dumps([h['size'], h['first_frame'] + 1, h['last_frame'] + 1, h['frame_rate']]))"
)


def _ezc3d_header(path: Path) -> list | str:
    try:
        res = subprocess.run([sys.executable, "-c", _EZC3D, str(path)], capture_output=True, text=True,
                             timeout=10)
    except subprocess.TimeoutExpired:
        return "timeout"
    if res.returncode:
        return (res.stderr.strip().splitlines() or ["failed"])[-1][:80]
    return json.loads(res.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--ezc3d", action="store_true")
    args = ap.parse_args()
    files = sorted(p for p in (DATA / "c3d-corpus").iterdir() if p.suffix.lower() == ".c3d")
    per_file = []
    for path in files:
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            read_c3d_header(path)
            times.append(time.perf_counter() - t0)
        per_file.append(statistics.median(times))
    report: dict = {
        "files": len(files),
        "median_us_per_header": round(1e6 * statistics.median(per_file), 1),
        "max_us_per_header": round(1e6 * max(per_file), 1),
    }
    if args.ezc3d:
        same, differ, unreadable = 0, {}, {}
        for path in files:
            h = read_c3d_header(path)
            mine = [h.n_points, h.first_frame, h.last_frame, round(h.rate, 3)]
            theirs = _ezc3d_header(path)
            if isinstance(theirs, str):
                unreadable[path.name] = theirs
            elif mine == [theirs[0], theirs[1], theirs[2], round(theirs[3], 3)]:
                same += 1
            else:
                differ[path.name] = {"header": mine, "ezc3d": theirs}
        report.update(agree_with_ezc3d=same, differ=differ, ezc3d_cannot_read=unreadable)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
