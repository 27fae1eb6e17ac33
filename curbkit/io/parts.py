"""Resumable work in numbered parts: a stage that writes its result part by part survives an
interruption and resumes at the first part that is missing (or was written with another key).

``parts = ResumableParts(directory, key, load)``; ``parts.done(k)`` says whether part ``k`` is on
disk with this ``key`` (a damaged part counts as missing), ``parts.write(k, artifact)`` saves one
(the artifact's ``save(path)``, which is atomic), ``parts.load_all()`` every part seen or written so
far, ``parts.rescan()`` looks again (other processes write parts of one stage at once, each its
own), ``parts.clear()`` removes them once the stage has written its result.  Any artifact of
:mod:`curbkit.io.artifacts` (``.meta['key']``, ``.save(path)``) works.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from curbkit.io.artifacts import read_key

__all__ = ["ResumableParts"]


class ResumableParts:
    def __init__(self, directory: str | Path, key: str, load: Callable[[Path], Any], fresh: bool = False):
        self.directory = Path(directory)
        self.key = key
        self._load = load
        self._done: dict[int, bool] = {}
        if fresh and self.directory.exists():
            shutil.rmtree(self.directory)
        self.directory.mkdir(parents=True, exist_ok=True)

    def path(self, k: int) -> Path:
        return self.directory / f"part_{k:05d}.npz"

    def done(self, k: int) -> bool:
        if k not in self._done:
            self._done[k] = self._valid(k)
        return self._done[k]

    def _valid(self, k: int) -> bool:
        """On disk with this key (a damaged part reads as no key, and is recomputed)."""
        return read_key(self.path(k)) == self.key

    def write(self, k: int, artifact) -> None:
        artifact.save(self.path(k))
        self._done[k] = True

    def count(self) -> int:
        """One past the highest part seen so far (done or written)."""
        return max([0, *(k + 1 for k, d in self._done.items() if d)])

    def load_all(self) -> list:
        """Every part up to the highest seen that is on disk with this key (never a stale one)."""
        return [self._load(self.path(k)) for k in range(self.count()) if self.done(k)]

    def rescan(self) -> None:
        """Forget what was seen: the parts are looked at again (another process may have written them)."""
        self._done.clear()

    def clear(self) -> None:
        shutil.rmtree(self.directory, ignore_errors=True)
