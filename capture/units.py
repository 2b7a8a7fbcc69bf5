"""Parsing of the units users type: durations and resolutions."""

from __future__ import annotations

import re
from fractions import Fraction

from capture.errors import EvhdrError

_UNITS_US = {"us": 1, "µs": 1, "ms": 1000, "s": 1_000_000, "min": 60_000_000}
_DURATION = re.compile(r"^\s*([0-9.]+(?:/[0-9.]+)?)\s*(us|µs|ms|s|min)?\s*$")


def parse_duration_us(text: str | float | int, what: str = "duration") -> int:
    """'2s', '500ms', '1/30s', '250us', '3min' -> integer microseconds; a bare number is
    seconds."""
    if isinstance(text, int | float):
        return int(round(float(text) * 1e6))
    m = _DURATION.match(str(text))
    if not m:
        raise EvhdrError(f"{what} {text!r} is not a duration; write e.g. 2s, 500ms, 1/30s, 250us.")
    num, unit = m.groups()
    try:
        value = Fraction(num) if "/" in num else Fraction(float(num))
    except (ValueError, ZeroDivisionError):
        raise EvhdrError(f"{what} {text!r} is not a duration; write e.g. 2s or 1/30s.") from None
    us = int(round(float(value * _UNITS_US[unit or "s"])))
    if us <= 0:
        raise EvhdrError(f"{what} {text!r} must be positive.")
    return us


def parse_resolution(text: str) -> tuple[int, int]:
    """'346x260' -> (346, 260)."""
    m = re.match(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$", text)
    if not m:
        raise EvhdrError(f"resolution {text!r} is not WIDTHxHEIGHT, e.g. 346x260.")
    return int(m.group(1)), int(m.group(2))
