"""The base of every settings model read from a file or an option: strict types, unknown keys refused.

Strict means what a user of a TOML file expects of a number field: ``true`` is not a number (a
lax model reads it as 1), nor is ``"5"``; an integer field takes no ``2.0``. Integers are accepted
where a real number is expected. Non-finite numbers (``inf``, ``nan``) are refused everywhere.
Tables from TOML arrive as lists; :data:`Pair` takes a two-element list where the model keeps a
tuple.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict

STRICT = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)
"""The configuration every settings model shares."""


class Settings(BaseModel):
    """A settings model: strict types, unknown keys refused, no infinities or NaN."""

    model_config = STRICT


WHOLE_TOLERANCE = 1e-9
"""Relative tolerance of "a whole number of" (periods in a duration, steps in a period)."""


def whole_multiple(length: float, unit: float) -> bool:
    """``length`` is a whole number (at least one) of ``unit`` (to :data:`WHOLE_TOLERANCE`)."""
    count = round(length / unit)
    return count >= 1 and abs(count * unit - length) <= WHOLE_TOLERANCE * max(length, unit)


def _list_as_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


Pair = Annotated[tuple[float, float], BeforeValidator(_list_as_tuple)]
"""Two real numbers, from a TOML or JSON list or a tuple (each element strictly a number)."""


__all__ = ["Pair", "STRICT", "Settings", "WHOLE_TOLERANCE", "whole_multiple"]
