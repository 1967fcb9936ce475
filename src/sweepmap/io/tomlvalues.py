"""Checks shared by every TOML reader (session, calibration, scenario files).

TOML integers are 64-bit (TOML 1.0), but ``tomllib`` reads longer ones, which no float can
hold (``10**400`` overflows); a boolean is an ``int`` in Python but never a number here.
"""

from __future__ import annotations

from typing import Final

#: The largest TOML integer.
TOML_INT_MAX: Final = 2**63 - 1


def too_long(value: object) -> bool:
    """An integer outside the 64-bit range of TOML."""
    return isinstance(value, int) and not isinstance(value, bool) and abs(value) > TOML_INT_MAX


def is_number(value: object) -> bool:
    """A TOML number: an int within 64 bits or a float, not a boolean."""
    return isinstance(value, int | float) and not isinstance(value, bool) and not too_long(value)


def short(value: object) -> str:
    """``repr(value)`` cut to 60 characters, for error messages."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


__all__ = ["TOML_INT_MAX", "is_number", "short", "too_long"]
