"""One look per scheme, shared by the PNG figures (matplotlib) and the HTML reports (plotly).

The colours are the Okabe–Ito palette (Wong, *Nature Methods* 8, 441, 2011), chosen to stay
distinguishable with the common colour-vision deficiencies, plus its grey. Colour is never the only
cue: schemes that drive the converter's current are dashed, the open-loop schemes dotted, the
optimum is the heavy black line, and every trace is named in a legend.
"""

from __future__ import annotations

from dataclasses import dataclass

BLACK = "#000000"
ORANGE = "#E69F00"
SKY_BLUE = "#56B4E9"
BLUISH_GREEN = "#009E73"
YELLOW = "#F0E442"
BLUE = "#0072B2"
VERMILLION = "#D55E00"
REDDISH_PURPLE = "#CC79A7"
GREY = "#999999"

OKABE_ITO = (ORANGE, SKY_BLUE, BLUISH_GREEN, YELLOW, BLUE, VERMILLION, REDDISH_PURPLE, BLACK)
"""The eight Okabe–Ito colours."""

GROUND = "#d9c8a9"
"""Fill of the road profile (a background, not a data colour)."""

YES = BLUE
"""Flag colour of a satisfied condition (crossed, practicable) in tables and maps; its text says so too."""
NO = VERMILLION
"""Flag colour of a failed condition."""


@dataclass(frozen=True)
class Look:
    """How one scheme is drawn: colour, dash pattern and line width (in plotly's pixels)."""

    colour: str
    dash: str = "solid"
    width: float = 1.6

    @property
    def matplotlib_dash(self) -> str | tuple:
        """The dash pattern as a matplotlib ``linestyle``."""
        return {"solid": "-", "dash": "--", "dot": ":", "dashdot": "-.", "longdash": (0, (8, 3))}[self.dash]

    @property
    def matplotlib_width(self) -> float:
        """The line width in points (plotly's pixel widths drawn at 90 dpi)."""
        return 0.75 * self.width


SCHEMES: dict[str, Look] = {
    "open_loop_voltage": Look(GREY, "dot"),
    "open_loop_current": Look(YELLOW, "longdash", 2.0),
    "pid_voltage": Look(VERMILLION),
    "p_current": Look(REDDISH_PURPLE, "dash"),
    "pid_voltage_tuned": Look(SKY_BLUE, "dashdot"),
    "mpc_voltage": Look(BLUE),
    "mpc_current": Look(ORANGE, "dash"),
    "economic_mpc": Look(BLUISH_GREEN, "solid", 2.0),
    "optimum": Look(BLACK, "solid", 2.4),
}
"""The look of every built-in scheme; pairs that differ only in the manipulated variable (PID-V and
P-I, MPC-V and MPC-I) differ in colour and in dash."""

_EXTRA = (Look(GREY, "dash"), Look(BLUE, "dot"), Look(VERMILLION, "dashdot"), Look(BLUISH_GREEN, "dot"))


def look(scheme: str) -> Look:
    """The look of ``scheme``; other schemes (a replayed schedule, a study's horizon label) take the
    look of the scheme their name starts with, or a grey/dotted fallback chosen by name."""
    if scheme in SCHEMES:
        return SCHEMES[scheme]
    for name in sorted(SCHEMES, key=len, reverse=True):
        if scheme.startswith(name):
            return SCHEMES[name]
    return _EXTRA[sum(scheme.encode()) % len(_EXTRA)]
