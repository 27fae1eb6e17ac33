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


def module_at(rev: str, path: str):
    """The module ``path`` (a file of this repository) as it was at git revision ``rev``, imported
    under its own name so the same run can time it against today's (its imports resolve to
    today's package)."""
    import subprocess
    import sys
    import types
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    try:
        src = subprocess.run(
            ["git", "show", f"{rev}:{path}"], cwd=root, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise SystemExit(f"{path} at {rev}: not readable from git here ({e}); pass another --against") from None
    name = f"{Path(path).stem}_at_{rev[:7]}"
    module = types.ModuleType(name)
    module.__file__ = f"{path}@{rev}"
    sys.modules[name] = module  # dataclasses look their module up
    exec(compile(src, module.__file__, "exec"), module.__dict__)
    return module
