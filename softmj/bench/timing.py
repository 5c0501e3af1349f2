"""Timing helpers for the benchmarks: best-of-repeats wall time of a callable per call."""

from __future__ import annotations

import time
from collections.abc import Callable


def seconds_per_call(function: Callable[[], object], calls: int, repeats: int = 3) -> float:
    """Best (least disturbed) mean wall time of `calls` consecutive calls, over `repeats` [s]."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            function()
        best = min(best, (time.perf_counter() - start) / calls)
    return best
