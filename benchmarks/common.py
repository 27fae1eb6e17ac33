"""Shared helpers of the benchmark scripts (run as ``python benchmarks/<name>.py``)."""

from __future__ import annotations

import json
import time

import numpy as np

from curbkit.paths import outputs_dir


def best_of(fn, repeat: int, warmup: bool = False) -> float:
    """Best wall time of ``repeat`` calls (seconds), after one untimed call when ``warmup``."""
    if warmup:
        fn()
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def write_result(name: str, result: dict) -> None:
    """``outputs/benchmarks/<name>.json``."""
    dest = outputs_dir() / "benchmarks" / f"{name}.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(result, indent=2))
