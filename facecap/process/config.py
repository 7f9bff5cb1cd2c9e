"""Processing parameters from TOML files and ``section.key=value`` overrides.

A config file's tables are named like the stage fields of
:class:`~facecap.process.pipeline.ProcessParams` (``[detect]``, ``[track]``, ``[neutral]``,
``[rectify]``, ``[fap]``); its top-level keys are ProcessParams' own (``layout_path``,
``image_topic``). Any key left out keeps its default. Overrides (``--set detect.threshold=110``)
apply after the file, in order, the last one winning.

Every value is checked against its field's type, then by the stage's own dataclass
validation; each message names the key and where it came from (the file or the option).
"""

from __future__ import annotations

import math
import re
import tomllib
import typing
from collections.abc import Iterable
from dataclasses import dataclass, fields, is_dataclass, replace
from enum import Enum
from pathlib import Path
from types import NoneType, UnionType
from typing import Any

from facecap.errors import ParameterError
from facecap.paths import read_text_file
from facecap.process.detect import Method
from facecap.process.pipeline import ProcessParams

__all__ = [
    "SEED_THRESHOLD",
    "Setting",
    "build_params",
    "load_config",
    "parse_set",
    "valid_keys",
]

#: The original design's threshold: ``detect.method = "seed"`` uses it unless a threshold is set.
SEED_THRESHOLD = 125.0


@dataclass(frozen=True)
class Setting:
    """One parameter value and where it came from.

    Attributes
    ----------
    key : str
        ``"section.field"`` (``"detect.threshold"``) or a top-level field (``"layout_path"``).
    value : Any
        As parsed from TOML (str, int, float, bool, list), or None for "unset".
    origin : str
        What to name in a message: ``"params.toml"``, ``"--set detect.threshold=110"``.
    """

    key: str
    value: Any
    origin: str


def _sections() -> dict[str, type]:
    hints = typing.get_type_hints(ProcessParams)
    return {f.name: hints[f.name] for f in fields(ProcessParams) if is_dataclass(hints[f.name])}


def valid_keys() -> list[str]:
    """Every key a config file or ``--set`` accepts, ``"section.field"`` or top-level."""
    sections = _sections()
    keys = []
    for f in fields(ProcessParams):
        if f.name in sections:
            keys += [f"{f.name}.{g.name}" for g in fields(sections[f.name])]
        else:
            keys.append(f.name)
    return keys


def load_config(path: str | Path) -> list[Setting]:
    """Read a parameter file into settings, in file order.

    Relative paths in ``*_path`` keys are taken relative to the file's folder.

    Raises
    ------
    ParameterError
        The file is missing, a folder or device, not UTF-8, not TOML, or nests tables deeper
        than ``[section]``. Unknown keys and bad values are reported by :func:`build_params`.
    """
    path = Path(path)
    try:
        data = tomllib.loads(read_text_file(path, "config file", "--config"))
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(f"config file {path} is not valid TOML: {e}") from None
    settings = []
    for name, value in data.items():
        items = value.items() if isinstance(value, dict) else [(None, value)]
        for key, v in items:
            full = name if key is None else f"{name}.{key}"
            if isinstance(v, dict):
                raise ParameterError(
                    f"{path}: [{full}] is a table; parameters go one level deep ([section] key)"
                )
            if full.rsplit(".", 1)[-1].endswith("_path") and isinstance(v, str):
                v = str(path.parent / Path(v).expanduser()) if v else v
            settings.append(Setting(full, v, str(path)))
    return settings


def parse_set(text: str, origin: str | None = None) -> Setting:
    """Parse ``section.key=value``; the value is a TOML scalar or list, a bare word is text.

    ``none`` unsets a field that may be unset (``--set neutral.frame=none``).

    Raises
    ------
    ParameterError
        No ``=``, or no key before it.
    """
    origin = origin or f"--set {text}"
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key:
        raise ParameterError(f"{origin}: write section.key=value, e.g. detect.threshold=110")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word, such as seed or pose3d
    if isinstance(value, str) and raw.lower() == "none":
        value = None
    return Setting(key, value, origin)


def build_params(settings: Iterable[Setting], base: ProcessParams | None = None) -> ProcessParams:
    """Apply `settings` in order to `base` (the defaults) and validate the result.

    ``detect.method = "seed"`` without a ``detect.threshold`` uses :data:`SEED_THRESHOLD`.

    Raises
    ------
    ParameterError
        An unknown section or key (the message lists the valid ones), a value of the wrong type,
        or one the stage's dataclass rejects; each names the key and its origin.
    """
    base = base or ProcessParams()
    sections = _sections()
    top_hints = typing.get_type_hints(ProcessParams)
    chosen: dict[str, dict[str, tuple[Any, str]]] = {}
    top: dict[str, Any] = {}
    for s in settings:
        section, dot, name = s.key.partition(".")
        if section in sections and dot:
            cls = sections[section]
            hints = typing.get_type_hints(cls)
            if name not in hints or name not in {f.name for f in fields(cls)}:
                raise ParameterError(
                    f"{s.origin}: unknown key {s.key}; [{section}] has: "
                    f"{', '.join(f.name for f in fields(cls))}"
                )
            value = _coerce(s.value, hints[name], s.key, s.origin)
            chosen.setdefault(section, {})[name] = (value, s.origin)
        elif not dot and section in top_hints and section not in sections:
            top[section] = _coerce(s.value, top_hints[section], s.key, s.origin)
        else:
            where = f"[{section}] needs a key: {section}.KEY" if section in sections else ""
            raise ParameterError(
                f"{s.origin}: unknown key {s.key}{'; ' + where if where else ''}; valid sections: "
                f"{', '.join(sections)}; top-level keys: "
                f"{', '.join(k for k in top_hints if k not in sections)}"
            )
    detect = chosen.get("detect", {})
    method = detect.get("method", (base.detect.method, ""))[0]
    if method is Method.SEED and "threshold" not in detect:
        detect["threshold"] = (SEED_THRESHOLD, "detect.method = seed")
        chosen["detect"] = detect
    stages = {}
    for section, values in chosen.items():
        try:
            stages[section] = replace(
                getattr(base, section), **{k: v for k, (v, _) in values.items()}
            )
        except ParameterError as e:
            named = re.match(rf"{section}\.(\w+)", str(e))
            origins = (
                [values[named.group(1)][1]]
                if named and named.group(1) in values
                else sorted({o for _, o in values.values()})
            )
            raise ParameterError(f"{', '.join(origins)}: {e}") from None
    return replace(base, **stages, **top)


def _describe(tp: Any) -> str:
    if isinstance(tp, UnionType) or typing.get_origin(tp) is typing.Union:
        inner = [a for a in typing.get_args(tp) if a is not NoneType]
        return " or ".join(_describe(a) for a in inner) + " or none"
    if isinstance(tp, type) and issubclass(tp, Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        count = "" if len(args) == 2 and args[1] is Ellipsis else f"{len(args)} "
        return f"a list of {count}finite numbers"
    return {float: "a finite number", int: "an integer", bool: "true or false", str: "text"}.get(
        tp, str(tp)
    )


def _coerce(value: Any, tp: Any, key: str, origin: str) -> Any:
    """`value` as a field of type `tp` wants it; ParameterError naming `key` otherwise."""
    out = _convert(value, tp)
    if out is _BAD:
        raise ParameterError(f"{origin}: {key} = {value!r} must be {_describe(tp)}")
    return out


_BAD = object()


def _convert(value: Any, tp: Any) -> Any:
    if isinstance(tp, UnionType) or typing.get_origin(tp) is typing.Union:
        args = typing.get_args(tp)
        if value is None and NoneType in args:
            return None
        for a in args:
            if a is not NoneType and (out := _convert(value, a)) is not _BAD:
                return out
        return _BAD
    if value is None:
        return _BAD
    if isinstance(tp, type) and issubclass(tp, Enum):
        try:
            return tp(value.lower() if isinstance(value, str) else value)
        except ValueError:
            return _BAD
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            return _BAD
        kinds = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else list(args)
        if len(kinds) != len(value):
            return _BAD
        items = [_convert(v, k) for v, k in zip(value, kinds, strict=True)]
        return _BAD if any(i is _BAD for i in items) else tuple(items)
    if tp is bool:
        return value if isinstance(value, bool) else _BAD
    if isinstance(value, bool):
        return _BAD
    if tp is float:
        if not isinstance(value, (int, float)):
            return _BAD
        try:
            number = float(value)
        except OverflowError:  # an integer beyond float range
            return _BAD
        # nan and inf are TOML floats, but no parameter means anything by them
        return number if math.isfinite(number) else _BAD
    if tp is int:
        return value if isinstance(value, int) else _BAD
    if tp is str:
        return value if isinstance(value, str) else _BAD
    return _BAD
