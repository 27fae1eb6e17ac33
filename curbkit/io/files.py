"""Atomic writes and the validated ``.npz`` artifacts every stage writes.

``save_npz(path, arrays, meta)`` writes numpy arrays plus a JSON ``meta`` string to ``path``
atomically (a ``.partial.npz`` renamed on success); ``load_npz(path, typed, plain, error, hint)``
reads one back without pickles, raising ``error`` with the file and field named when the file
is missing, a field is absent, or a typed field has the wrong dtype or trailing shape.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = ["atomic_write_text", "atomic_write_json", "save_npz", "load_npz", "check_lengths"]


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` via ``path.partial`` and a rename (parents created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    os.replace(tmp, path)


def atomic_write_json(path: str | Path, obj) -> None:
    """``obj`` as indented JSON, written atomically."""
    atomic_write_text(path, json.dumps(obj, indent=1))


def save_npz(path: str | Path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".partial.npz")
    np.savez(tmp, meta=np.array(json.dumps(meta)), **arrays)
    os.replace(tmp, path)


def load_npz(path: str | Path, typed: dict[str, tuple], plain: list[str], error: type[Exception],
             hint: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    """``(typed arrays, plain arrays, meta)``; ``typed`` maps names to ``(dtype, trailing shape)``,
    ``plain`` names are only required to exist; ``hint`` follows "not found" (what makes the file)."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {hint}")
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in [*typed, *plain, "meta"] if k not in z.files]
        if missing:
            raise error(f"{path}: missing field(s) {missing}")
        out = {}
        for k, (dtype, shape) in typed.items():
            a = z[k]
            if a.dtype != dtype or a.shape[1:] != shape:
                raise error(f"{path}: field '{k}': expected {np.dtype(dtype)} of shape (N, {shape}), got {a.dtype} {a.shape}")
            out[k] = a
        rest = {k: z[k] for k in plain}
        meta = json.loads(str(z["meta"]))
    return out, rest, meta


def check_lengths(path: str | Path, arrays: dict[str, np.ndarray], what: str, error: type[Exception]) -> None:
    """All of ``arrays`` one length, else ``error`` naming the file and the group."""
    n = {len(a) for a in arrays.values()}
    if len(n) > 1:
        raise error(f"{path}: {what} have different lengths {sorted(n)}")
