"""Event-loop lag: how late a 1 ms sleep wakes up. If the solver ran on the loop, this is where it shows."""

from __future__ import annotations

import asyncio
import time

import numpy as np


class LagMonitor:
    def __init__(self, interval: float = 0.001) -> None:
        self.interval = interval
        self._lags: list[float] = []
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run(), name="lag-monitor")

    async def _run(self) -> None:
        clock = time.perf_counter
        while True:
            t0 = clock()
            await asyncio.sleep(self.interval)
            self._lags.append(clock() - t0 - self.interval)

    async def stop(self) -> None:
        if self._task:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    def reset(self) -> None:
        self._lags = []

    def report(self) -> dict:
        lags = np.asarray(self._lags) * 1e3
        if lags.size == 0:
            return {"samples": 0}
        p = np.percentile(lags, [50, 99, 99.9])
        return {
            "samples": int(lags.size),
            "interval_ms": self.interval * 1e3,
            "lag_ms_p50": float(p[0]),
            "lag_ms_p99": float(p[1]),
            "lag_ms_p99_9": float(p[2]),
            "lag_ms_max": float(lags.max()),
        }
