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


def _submodel(annotation: Any) -> type[BaseModel] | None:
    """The model class of a field's annotation (``X`` or ``X | None``), if it is one."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for argument in getattr(annotation, "__args__", ()):
        if isinstance(argument, type) and issubclass(argument, BaseModel):
            return argument
    return None


def _model_at(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The (sub)model that holds the field at ``loc`` (``loc`` without the field itself)."""
    for part in loc:
        if model is None or not isinstance(part, str) or part not in model.model_fields:
            return None
        model = _submodel(model.model_fields[part].annotation)
    return model


def known_fields(model: type[BaseModel] | None, loc: tuple[Any, ...] = ()) -> list[str]:
    """The field names of the (sub)model at ``loc`` (for "unknown field" messages)."""
    holder = _model_at(model, loc)
    if holder is None:
        return []
    return [name for name, field in holder.model_fields.items() if not field.exclude]


def _allowed_range(model: type[BaseModel] | None, loc: tuple[Any, ...]) -> str | None:
    """Describe the bounds declared on a model field, e.g. ``(0, 1]`` or ``> 0``."""
    if not loc:
        return None
    holder = _model_at(model, loc[:-1])
    field = holder.model_fields.get(loc[-1]) if holder is not None and isinstance(loc[-1], str) else None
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
    loc = tuple(first.get("loc", ()))
    field = ".".join(str(part) for part in loc) or "value"
    if prefix:
        field = f"{prefix}.{field}"
    value = first.get("input")
    if first.get("type") == "missing":
        return InputError(f"{field}: required field is missing")
    if first.get("type") == "extra_forbidden":
        known = known_fields(model, loc[:-1])
        listed = f"; known: {', '.join(known)}" if known else "; check the spelling"
        return InputError(f"{field}: unknown field (value {value!r}){listed}")
    allowed = _allowed_range(model, loc)
    message = str(first.get("msg", "invalid value"))
    if isinstance(value, bool) and first.get("type") in ("float_type", "int_type"):
        message += " (true and false are not numbers)"
    message = message.removeprefix("Value error, ")
    if isinstance(value, dict) and first.get("type") == "value_error":
        # a check of the table as a whole: the message names the fields, the table is not repeated
        return InputError(f"{prefix or 'settings'}: {message}" if not loc else f"{field}: {message}")
    text = f"{field} = {value!r} is invalid: {message}"
    if allowed is not None:
        text += f" (allowed range {allowed})"
    return InputError(text)
