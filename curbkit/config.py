"""Typed configuration machinery: strict YAML overrides of frozen dataclasses.

Each concern keeps its config dataclass beside the code it configures (the simulator's in
:mod:`curbkit.sim.config`, a stage's in its stage module, an algorithm's parameters in its
algorithm module); :func:`apply_overrides` applies a nested dict or a YAML file of overrides.
An unknown key anywhere is an error (with a suggestion), never ignored; the resolved config is
written next to every output (``to_dict``).
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import yaml

from curbkit.errors import CurbkitError

__all__ = ["ConfigError", "to_dict", "apply_overrides", "read_overrides", "load_overrides", "check_ranges", "read_yaml"]


class ConfigError(CurbkitError, ValueError):
    pass


def check_ranges(cfg: Any, **rules: str) -> None:
    """Range-check fields of a config where it is built (``__post_init__``), so a bad value stops the
    run at start-up with the field named, never minutes later or as a silently empty result. Each
    rule is ``field="> 0"``, ``">= 0"``, ``"> 1"``, ``">= 1"``, ``"in [0, 1]"``, ``"in (0, 1)"``,
    ``"count >= 1"`` (a whole number) or ``"one of a|b|c"``; ``" or None"`` after a rule also allows None."""
    name = type(cfg).__name__
    tests = {
        "> 0": lambda x: x > 0,
        ">= 0": lambda x: x >= 0,
        "> 1": lambda x: x > 1,
        ">= 1": lambda x: x >= 1,
        "in [0, 1]": lambda x: 0 <= x <= 1,
        "in (0, 1)": lambda x: 0 < x < 1,
    }
    for key, rule in rules.items():
        v = getattr(cfg, key)
        base = rule.removesuffix(" or None")
        if v is None and base != rule:
            continue
        if base.startswith("one of "):
            ok = v in base[len("one of ") :].split("|")
        elif base == "count >= 1":
            ok = isinstance(v, int) and not isinstance(v, bool) and v >= 1
        else:
            num = isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and abs(v) != float("inf")
            ok = num and tests[base](v)
        if not ok:
            raise ConfigError(f"config: {name}.{key}: expected {rule}, got {v!r}")


def to_dict(cfg: Any) -> Any:
    if is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in fields(cfg)}
    if isinstance(cfg, tuple):
        return [to_dict(x) for x in cfg]
    return cfg


def apply_overrides(cfg: Any, overrides: dict, where: str = "") -> Any:
    """A copy of dataclass ``cfg`` with ``overrides`` (nested dict) applied; unknown keys raise."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"config{where}: expected a mapping, got {overrides!r}")
    known = {f.name: f for f in fields(cfg)}
    changes = {}
    for key, value in overrides.items():
        if key not in known:
            close = difflib.get_close_matches(str(key), list(known), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(
                f"config: unknown key '{where.lstrip('.')}{'.' if where else ''}{key}'{hint}; known: {sorted(known)}"
            )
        current = getattr(cfg, key)
        if current is None and value is not None:  # an optional field switched on: type from its annotation
            current = _example(str(known[key].type))
        if value is None and "None" in str(known[key].type):  # an optional field may be switched off
            changes[key] = None
        elif is_dataclass(current):
            changes[key] = apply_overrides(current, value, f"{where}.{key}")
        else:
            changes[key] = _coerce(current, value, f"{where.lstrip('.')}{'.' if where else ''}{key}")
    return dataclasses.replace(cfg, **changes)


def _example(annotation: str) -> Any:
    """A value of the type an optional field's annotation names (``float | None`` -> 0.0), for
    checking what YAML gives it; None (anything goes) for other annotations."""
    kinds = [t.strip() for t in annotation.split("|") if t.strip() != "None"]
    return {"bool": False, "float": 0.0, "int": 0, "str": ""}.get(kinds[0]) if len(kinds) == 1 else None


def _coerce(current: Any, value: Any, name: str) -> Any:
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config: '{name}' expects true/false, got {value!r}")
        return value
    if isinstance(current, tuple) and all(isinstance(c, str) for c in current):
        # a list of names (drives, semantic sources, methods; an empty default too): any length, strings
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"config: '{name}' expects a list of strings, got {value!r}")
        return tuple(value)
    if isinstance(current, tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(current):
            raise ConfigError(f"config: '{name}' expects a list of {len(current)} values, got {value!r}")
        return tuple(_coerce(c, v, name) for c, v in zip(current, value))
    if isinstance(current, (int, float)) and not isinstance(current, bool):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config: '{name}' expects a number, got {value!r}")
        if isinstance(current, int) and not float(value).is_integer():
            raise ConfigError(f"config: '{name}' expects an integer, got {value!r}")
        return type(current)(value)
    if isinstance(current, str) and not isinstance(value, str):
        raise ConfigError(f"config: '{name}' expects a string, got {value!r}")
    return value


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that rejects a key given twice in one mapping."""


def _strict_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False):
    loader.flatten_mapping(node)
    seen: dict = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        try:
            first = seen.setdefault(key, key_node.start_mark.line + 1)
        except TypeError:  # an unhashable key: let the base constructor report it
            continue
        if first != key_node.start_mark.line + 1:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"key '{key}' is given twice (line {first} and line {key_node.start_mark.line + 1}); keep one",
                key_node.start_mark,
            )
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _strict_mapping)


def read_yaml(path: str | Path, error: type[Exception], what: str):
    """The YAML document at ``path`` (strict: no duplicate keys); ``error`` names the file for a
    missing or unreadable file (``what`` says which) or invalid YAML."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: {what} not found")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{path}: cannot read the {what}: {e}") from None
    try:
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as e:
        raise error(f"{path}: not valid YAML: {e}") from None


def read_overrides(path: str | Path) -> dict:
    """A YAML file of config overrides (empty file: none)."""
    return read_yaml(Path(path), ConfigError, "config overrides file") or {}


def load_overrides(cfg: Any, path: str | Path) -> Any:
    """``cfg`` with the overrides of the YAML file ``path`` applied; errors name the file."""
    try:
        return apply_overrides(cfg, read_overrides(path))
    except ConfigError as e:
        msg = str(e)
        raise ConfigError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from None
