"""Files written whole or not at all, YAML read strictly, and one run per output directory.

* Atomic writes: text, JSON and ``.npz`` files are written to a hidden partial file whose name is
  unique to the process (:func:`partial_path`: ``.NAME.<pid>-<token>.partial``) and renamed, so two
  processes never write the same temporary file and a killed one leaves no half file under the
  real name.  ``save_npz(path, arrays, meta)`` stores numpy arrays plus a JSON ``meta`` string;
  :mod:`curbkit.io.artifacts` reads them back, validated (the zip's CRC32 of every array is
  checked before a cached file is trusted).
* :func:`read_yaml` (from :mod:`curbkit.config`): the YAML loader of every user file (rig,
  camchain, config overrides, drive manifest); a key given twice in one mapping is an error naming
  the file, the key and both lines (PyYAML keeps the later value silently).
* :class:`OutputLock`: an exclusive lock on an output directory (``.curbkit.lock``, ``flock``, held
  by the process, released when it exits however it exits); a second run on the same directory
  is refused with the holder's PID.
* :func:`writing`: an OS error while writing (permission, disk full, read-only file system) as an
  :class:`OutputError` naming the path and what was being written.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import secrets
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from curbkit.config import read_yaml
from curbkit.errors import CurbkitError

__all__ = [
    "OutputError",
    "OutputLock",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "partial_path",
    "read_yaml",
    "save_npz",
    "writing",
]


class OutputError(CurbkitError, OSError):
    """An output that cannot be written (permission, disk full, in use by another run); names the path.
    ``str(e)`` is the message alone; ``e.errno`` the OS error number, when there is one."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.errno = code

    def __reduce__(self):  # pickled back from a worker process with its code
        return type(self), (str(self), self.errno)


def partial_path(path: str | Path, suffix: str = "") -> Path:
    """A temporary name beside ``path``, unique to this process and call (hidden, ``.partial``; plus
    ``suffix`` for writers that insist on one, like ``np.savez``'s ``.npz``)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(3)}.partial{suffix}")


@contextmanager
def writing(path: str | Path, what: str):
    """OS errors in the block become an :class:`OutputError` naming ``path`` and ``what`` was written."""
    try:
        yield
    except OutputError:
        raise
    except OSError as e:
        reason = {
            errno.EACCES: "permission denied",
            errno.EPERM: "operation not permitted",
            errno.ENOSPC: "no space left on the device",
            errno.EFBIG: "file too large for the file system (disk quota or file size limit)",
            errno.EROFS: "read-only file system",
            errno.EDQUOT: "disk quota exceeded",
        }.get(e.errno, e.strerror or str(e))
        where = e.filename or path
        raise OutputError(f"{where}: cannot write {what}: {reason}", e.errno) from None


@contextmanager
def atomic_path(path: str | Path, suffix: str = ""):
    """``with atomic_path(path) as tmp:`` write ``tmp``; on success it is renamed onto ``path``, on
    failure removed; OS errors of the directory and the rename are :class:`OutputError` naming
    ``path`` (wrap the writing itself in :func:`writing` where its errors are the output's)."""
    path = Path(path)
    tmp = partial_path(path, suffix)
    try:
        with writing(path.parent, "the output directory"):
            path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp  # the caller's own errors stay its own (a recording wraps a whole stage)
        with writing(path, path.name):
            os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via a partial file and a rename (parents created)."""
    with atomic_path(Path(path)) as tmp, writing(path, Path(path).name):
        tmp.write_text(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a partial file and a rename (parents created)."""
    with atomic_path(Path(path)) as tmp, writing(path, Path(path).name):
        tmp.write_bytes(data)


def atomic_write_json(path: str | Path, obj) -> None:
    """``obj`` as indented JSON, written atomically."""
    atomic_write_text(path, json.dumps(obj, indent=1))


def save_npz(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """``arrays`` and ``meta`` (as JSON) in one uncompressed ``.npz``, written atomically."""
    with atomic_path(Path(path), ".npz") as tmp, writing(path, Path(path).name):
        np.savez(tmp, meta=np.array(json.dumps(meta)), **arrays)


class OutputLock:
    """An exclusive, process-held lock on the directory ``root`` (``root/.curbkit.lock`` with the
    holder's PID); ``with OutputLock(out, "the main job"):``.  Re-entrant within one process (a
    stage inside the main job locks the same directory again)."""

    FILENAME = ".curbkit.lock"
    _held: dict[Path, list[int]] = {}  # directory -> [nesting count, the lock file's descriptor]

    def __init__(self, root: str | Path, what: str = "curbkit") -> None:
        self.root = Path(root).resolve()
        self.what = what

    def __enter__(self) -> OutputLock:
        if self.root in self._held:
            self._held[self.root][0] += 1
            return self
        path = self.root / self.FILENAME
        with writing(self.root, "the output lock"):
            self.root.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise OutputError(
                f"{self.root}: in use by another curbkit run (PID {holder}); wait for it to finish "
                f"or choose another --out",
                errno.EBUSY,
            ) from None
        try:
            with writing(path, "the output lock"):
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except BaseException:
            os.close(fd)
            raise
        self._held[self.root] = [1, fd]
        return self

    def __exit__(self, *exc) -> None:
        held = self._held[self.root]
        held[0] -= 1
        if held[0] == 0:  # whichever instance leaves last releases it
            del self._held[self.root]
            os.close(held[1])  # closing releases the flock; the file stays (its PID is stale, harmless)
