"""Ground types: the wheel-ground contact of each terrain segment, as data with sources.

The built-in grounds are in ``offroad_mpc/data/grounds.toml`` (every value with its source); a
scenario may define more in ``[grounds.NAME]`` tables with the same keys. A ground is either
``rigid`` (no slip: the ground transmits whatever torque the wheels give, the thesis's simulated
plant) or a slip ground with Burckhardt's friction-slip curve

    mu(s) = c1 (1 - exp(-c2 s)) - c3 s      (0 <= s <= 1, odd in s)

and a rolling-resistance coefficient (omitted: the robot's own ``rolling_resistance``). The curve
itself is the law :func:`offroad_mpc.physics.laws.burckhardt_friction`; here its parameters are
checked: ``c1 > 0`` and ``c2 > 0``, ``c3 >= 0``, a curve that rises from ``s = 0`` to a peak
(``c1 c2 > c3``: otherwise the friction is never positive) and a positive sliding friction
(``c1 (1 - exp(-c2)) > c3``). Bad data is one :class:`InputError` line naming the field.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from typing import Any, Literal, Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from offroad_mpc.core.errors import InputError, input_error_from_validation

GROUNDS_RESOURCE = "grounds.toml"
RIGID = "rigid"
"""The no-slip ground (the thesis's plant) and the default ground of every terrain."""


class GroundSpec(BaseModel):
    """One ``[grounds.NAME]`` table."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    description: str = ""
    contact: Literal["slip", "rigid"] = "slip"
    c1: float | None = Field(None, gt=0, le=10, description="Burckhardt c1: the curve's scale (mu > 0 needs c1 > 0)")
    c2: float | None = Field(None, gt=0, le=1e4, description="Burckhardt c2: rise with slip")
    c3: float | None = Field(None, ge=0, le=10, description="Burckhardt c3: fall beyond the peak")
    rolling_resistance: float | None = Field(None, ge=0, lt=1, description="f on this ground (default: the robot's)")
    warning_ground: str | None = Field(None, description="rigid: the ground whose adhesion the slip warning uses")
    source: str = ""

    @model_validator(mode="after")
    def _curve(self) -> "GroundSpec":
        if self.contact == "rigid":
            for key in ("c1", "c2", "c3"):
                if getattr(self, key) is not None:
                    raise ValueError(f"{key} does not apply to a rigid ground (it has no friction curve)")
            return self
        if self.warning_ground is not None:
            raise ValueError("warning_ground applies to a rigid ground only")
        missing = [key for key in ("c1", "c2", "c3") if getattr(self, key) is None]
        if missing:
            raise ValueError(f"a slip ground needs c1, c2 and c3 (missing {', '.join(missing)})")
        return self


def _curve_error(name: str, spec: GroundSpec) -> InputError | None:
    """The one-line error of a curve with no peak or no positive sliding friction (None if fine)."""
    if spec.contact == "rigid":
        return None
    c1, c2, c3 = spec.c1, spec.c2, spec.c3
    if c1 * c2 <= c3:
        return InputError(
            f"grounds.{name}.c3 = {c3!r} is invalid: the curve has no peak (mu(s) does not rise from s = 0: "
            f"needs c3 < c1 c2 = {c1 * c2:g})"
        )
    sliding = c1 * (1.0 - math.exp(-c2)) - c3
    if sliding <= 0.0:
        return InputError(
            f"grounds.{name}.c3 = {c3!r} is invalid: the sliding friction mu(1) = {sliding:.3g} <= 0 "
            f"(needs c3 < c1 (1 - exp(-c2)) = {c1 * (1.0 - math.exp(-c2)):g})"
        )
    return None


@dataclass(frozen=True)
class Ground:
    """A ground type as the plant, the planners and the metrics read it."""

    name: str
    description: str
    contact: str
    c1: float
    c2: float
    c3: float
    rolling_resistance: float | None
    warning_ground: str | None
    source: str

    @property
    def rigid(self) -> bool:
        return self.contact == "rigid"

    def rolling_resistance_for(self, robot_rolling_resistance: float) -> float:
        """f on this ground for a robot whose own coefficient is ``robot_rolling_resistance``."""
        return robot_rolling_resistance if self.rolling_resistance is None else self.rolling_resistance

    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {"name": self.name, "contact": self.contact, "description": self.description}
        if not self.rigid:
            data.update(c1=self.c1, c2=self.c2, c3=self.c3)
        data["rolling_resistance"] = self.rolling_resistance
        if self.warning_ground:
            data["warning_ground"] = self.warning_ground
        data["source"] = self.source
        return data


def ground_from_spec(name: str, spec: GroundSpec) -> Ground:
    error = _curve_error(name, spec)
    if error is not None:
        raise error
    nan = float("nan")
    return Ground(
        name=name, description=spec.description, contact=spec.contact,
        c1=nan if spec.c1 is None else float(spec.c1), c2=nan if spec.c2 is None else float(spec.c2),
        c3=nan if spec.c3 is None else float(spec.c3), rolling_resistance=spec.rolling_resistance,
        warning_ground=spec.warning_ground, source=spec.source,
    )


def parse_grounds(tables: Mapping[str, Any], where: str = "grounds") -> dict[str, Ground]:
    """Validate ``{name: table}`` into grounds; errors name ``grounds.NAME.FIELD``."""
    if not isinstance(tables, Mapping):
        raise InputError(f"{where}: expected tables of ground parameters, got {type(tables).__name__}")
    out: dict[str, Ground] = {}
    for name, table in tables.items():
        if not isinstance(table, Mapping):
            raise InputError(f"{where}.{name}: expected a table of parameters, got {type(table).__name__}")
        try:
            spec = GroundSpec(**table)
        except ValidationError as error:
            first = error.errors()[0]
            if not first.get("loc"):  # a check across fields: name the table, not a field
                raise InputError(f"{where}.{name}: {str(first.get('msg', '')).removeprefix('Value error, ')}") from None
            raise input_error_from_validation(error, GroundSpec, prefix=f"{where}.{name}") from None
        out[str(name)] = ground_from_spec(str(name), spec)
    return out


@lru_cache(maxsize=1)
def builtin_grounds() -> dict[str, Ground]:
    """The grounds of ``data/grounds.toml``."""
    text = resources.files("offroad_mpc.data").joinpath(GROUNDS_RESOURCE).read_text()
    return parse_grounds(tomllib.loads(text))


def ground_table(custom: Mapping[str, Ground] | None = None) -> dict[str, Ground]:
    """The built-in grounds with ``custom`` ones added (a custom ground may replace a built-in)."""
    table = dict(builtin_grounds())
    if custom:
        table.update(custom)
    for ground in table.values():
        if ground.warning_ground is not None and ground.warning_ground not in table:
            raise InputError(f"grounds.{ground.name}.warning_ground = {ground.warning_ground!r} is unknown; "
                             f"choose one of {', '.join(table)}")
    return table


def ground(name: str, table: Mapping[str, Ground] | None = None) -> Ground:
    """The ground called ``name`` (built-in unless ``table`` is given)."""
    grounds = builtin_grounds() if table is None else table
    if isinstance(name, Ground):
        return name
    key = str(name).strip()
    if key not in grounds:
        raise InputError(f"ground = {name!r} is unknown; choose one of {', '.join(grounds)}")
    return grounds[key]


def ground_names() -> tuple[str, ...]:
    return tuple(builtin_grounds())


__all__ = ["RIGID", "Ground", "GroundSpec", "builtin_grounds", "ground", "ground_names", "ground_table", "parse_grounds"]
