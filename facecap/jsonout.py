"""Strict JSON for everything facecap writes (reports, summaries, events): RFC 8259 has no NaN
or Infinity, so a number that is not finite is written as ``null`` ("not known"), and NumPy
scalars and arrays as plain numbers and lists."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["strict_json", "to_json_value"]


def to_json_value(value: Any) -> Any:
    """`value` with every non-finite float made None, NumPy types made Python's, tuples lists."""
    if isinstance(value, Mapping):
        return {k: to_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_value(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_json_value(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def strict_json(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`to_json_value` (`value`), refusing NaN and Infinity.

    Raises
    ------
    TypeError
        A value JSON cannot hold (a bug: reports hold numbers, text, lists and tables).
    """
    return json.dumps(to_json_value(value), allow_nan=False, **kwargs)
