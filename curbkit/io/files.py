"""Atomic writes: text, JSON and ``.npz`` files appear whole or not at all (written to a
``.partial`` file and renamed).  ``save_npz(path, arrays, meta)`` stores numpy arrays plus a JSON
``meta`` string; :mod:`curbkit.io.artifacts` reads them back, validated."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import yaml

__all__ = ["atomic_write_text", "atomic_write_json", "save_npz"]


def read_yaml(path: Path, error: type[Exception], what: str):
    """The YAML document at ``path``; ``error`` names the file for a missing file (``what`` says which)
    or invalid YAML."""
    if not path.is_file():
        raise error(f"{path}: {what} not found")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise error(f"{path}: not valid YAML: {e}") from None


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
