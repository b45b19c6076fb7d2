"""User-facing input errors: one line that names the field, the value and the allowed range."""

from __future__ import annotations

from typing import Any

import annotated_types
from pydantic import BaseModel, ValidationError


class InputError(ValueError):
    """Bad user input (parameters, terrain, scenario or data files).

    The message is a single line that names the offending field, the value given and what is
    allowed; the command line prints it and exits with status 2.
    """


def _allowed_range(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> str | None:
    """Describe the bounds declared on a model field, e.g. ``(0, 1]`` or ``> 0``."""
    field = None
    for part in loc:
        if model is None or not isinstance(part, str):
            return None
        field = model.model_fields.get(part)
        if field is None:
            return None
        annotation = field.annotation
        model = annotation if isinstance(annotation, type) and issubclass(annotation, BaseModel) else None
    if field is None:
        return None
    lower = upper = None
    lower_open = upper_open = False
    for item in field.metadata:
        if isinstance(item, annotated_types.Gt):
            lower, lower_open = item.gt, True
        elif isinstance(item, annotated_types.Ge):
            lower, lower_open = item.ge, False
        elif isinstance(item, annotated_types.Lt):
            upper, upper_open = item.lt, True
        elif isinstance(item, annotated_types.Le):
            upper, upper_open = item.le, False
    if lower is None and upper is None:
        return None
    if lower is not None and upper is not None:
        return f"{'(' if lower_open else '['}{lower:g}, {upper:g}{')' if upper_open else ']'}"
    if lower is not None:
        return f"{'>' if lower_open else '>='} {lower:g}"
    return f"{'<' if upper_open else '<='} {upper:g}"


def input_error_from_validation(
    error: ValidationError, model: type[BaseModel] | None = None, prefix: str = ""
) -> InputError:
    """Turn the first pydantic validation error into a one-line :class:`InputError`."""
    first = error.errors()[0]
    raised = first.get("ctx", {}).get("error")
    if isinstance(raised, InputError):
        return raised  # a validator that already wrote the one-line message
    loc = tuple(first.get("loc", ()))
    field = ".".join(str(part) for part in loc) or "value"
    if prefix:
        field = f"{prefix}.{field}"
    value = first.get("input")
    if first.get("type") == "missing":
        return InputError(f"{field}: required field is missing")
    if first.get("type") == "extra_forbidden":
        return InputError(f"{field}: unknown field (value {value!r}); check the spelling")
    allowed = _allowed_range(model, loc)
    message = str(first.get("msg", "invalid value"))
    message = message.removeprefix("Value error, ")
    text = f"{field} = {value!r} is invalid: {message}"
    if allowed is not None:
        text += f" (allowed range {allowed})"
    return InputError(text)
