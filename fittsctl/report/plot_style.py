"""The look of fittsctl's figures: one colour-blind-safe palette, one colour per role, two styles.

Colours are Okabe and Ito's palette (distinguishable with every common colour-vision deficiency);
each role (the plan, what MPC executed, a target size, the Monte Carlo estimate, ...) has one colour
in every panel and figure, and no figure pairs red with green. A style is an rcParams dictionary
applied with :func:`matplotlib.rc_context` around building and saving one figure, so matplotlib's
global state (and pyplot) is never touched.
"""

from __future__ import annotations

import math
import textwrap
from contextlib import AbstractContextManager
from dataclasses import dataclass

import matplotlib
import numpy as np
from matplotlib.colors import ListedColormap, to_hex, to_rgb
from matplotlib.figure import Figure
from matplotlib.legend_handler import HandlerPatch, HandlerTuple
from matplotlib.patches import Ellipse
from matplotlib.rcsetup import cycler
from matplotlib.transforms import ScaledTranslation

from fittsctl.errors import ConfigError

OKABE_ITO = {
    "black": "#000000",
    "orange": "#E69F00",
    "sky_blue": "#56B4E9",
    "bluish_green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish_purple": "#CC79A7",
}
ROLE_COLOURS = {
    "plan": OKABE_ITO["blue"],  # an offline plan, every plan of MPC, and the covariance they propagate
    "plan-feedback": OKABE_ITO["sky_blue"],  # the feedback plans of a fit (mode plan-feedback), lighter than the open-loop plans
    "mpc": OKABE_ITO["vermillion"],  # what MPC executed
    "mpc-ekf": OKABE_ITO["orange"],  # what MPC with an EKF executed (mode mpc-ekf), lighter than the true-state MPC
    "empirical": OKABE_ITO["reddish_purple"],  # Monte Carlo estimates (check-noise)
    "target": "#5F5F5F",
    "start": OKABE_ITO["black"],
    "samples": "#8C8C8C",
    "human": "#D9D9D9",
}
MODE_MARKERS = {"plan": "o", "plan-feedback": "^", "mpc": "s", "mpc-ekf": "D"}
"""Markers per mode, so the modes differ in greyscale print too."""
MUSCLE_COLOURS = tuple(OKABE_ITO[name] for name in ("blue", "blue", "orange", "orange", "reddish_purple", "reddish_purple"))
MUSCLE_LINE_STYLES = ("-", "--") * 3
"""A line look per muscle, in the order of the model's muscles (brachialis, lateral triceps, anterior deltoid,
posterior deltoid, biceps short, triceps long): one colour per antagonist pair (elbow, shoulder, biarticular),
solid for its flexor, dashed for its extensor; no green beside another colour's red."""
RADIUS_PALETTE = tuple(OKABE_ITO[name] for name in ("black", "orange", "sky_blue", "bluish_green", "reddish_purple"))
"""Target sizes, smallest first; the mode colours are left out so no target size reads as a mode."""
DISTANCE_PALETTE = tuple(OKABE_ITO[name] for name in ("black", "orange", "sky_blue", "reddish_purple"))
"""A few distances, shortest first: no mode colour (a fit line has its mode's) and no green beside MPC's vermillion."""
OPTIMUM_PALETTE = tuple(OKABE_ITO[name] for name in ("blue", "orange", "bluish_green", "reddish_purple", "sky_blue", "vermillion", "black"))
"""The distinct optima of multi-start planning, the best (least-cost) first; a not converged start is grey."""
SEQUENTIAL_MAP, SEQUENTIAL_SPAN = "viridis", (0.0, 0.85)
"""Ordered levels (target radii, or more distances than :data:`DISTANCE_PALETTE` holds): viridis, colour-blind safe and
ordered in lightness, smallest darkest, without its pale yellow end (a hollow marker's edge must show on white)."""
LEVEL_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "p")
"""Marker shapes of ordered levels (target radii), smallest first (cycling past ten)."""
LEVEL_SIZE_SPAN = (0.75, 1.6)
"""Marker sizes of ordered levels (target radii), in units of the style's ``lines.markersize``: the smallest level's
and the largest's, linear in the value between (so a reader sees the order, and a hollow marker keeps its hole)."""
LINE_STYLES = ("-", "--", ":", "-.")
CHI2_95_2DOF = 5.991464547107979
"""Chi-square quantile, 2 degrees of freedom, 95 % (-2 ln 0.05): a 2-D 95 % ellipse is sqrt(5.991) = 2.45 std wide."""

STYLES = ("paper", "notebook")
FIGSIZE_RANGE_IN = (1.0, 20.0)
"""Allowed width and height of ``--figsize``: 20 in at the highest dpi (1200) is 24,000 pixels."""
PAPER_COLUMN_IN, PAPER_PAGE_IN = 3.5, 7.0
"""A journal's single column (89 mm) and full page width (178 mm)."""

_COMMON = {
    "axes.prop_cycle": cycler(color=list(OKABE_ITO.values())),
    "pdf.fonttype": 42,  # TrueType in PDF and PS: journals refuse Type 3 fonts
    "ps.fonttype": 42,
    "legend.handlelength": 2.0,
}
_RC = {
    "paper": {
        **_COMMON,
        "font.size": 8.0, "axes.titlesize": 8.0, "axes.labelsize": 8.0, "xtick.labelsize": 7.0,
        "ytick.labelsize": 7.0, "legend.fontsize": 7.0, "figure.titlesize": 9.0,
        "lines.linewidth": 1.0, "lines.markersize": 3.0, "patch.linewidth": 0.6, "errorbar.capsize": 0.0,
        "axes.linewidth": 0.6, "axes.spines.top": False, "axes.spines.right": False, "axes.grid": False,
        "axes.titlepad": 3.0, "axes.labelpad": 2.0,
        "xtick.major.width": 0.6, "ytick.major.width": 0.6, "xtick.major.size": 2.5, "ytick.major.size": 2.5,
        "xtick.major.pad": 2.0, "ytick.major.pad": 2.0,
        "legend.frameon": False, "legend.borderaxespad": 0.3, "legend.labelspacing": 0.3, "legend.handletextpad": 0.5,
        "figure.constrained_layout.h_pad": 0.02, "figure.constrained_layout.w_pad": 0.02,
    },
    "notebook": {
        **_COMMON,
        "font.size": 11.0, "axes.titlesize": 11.0, "axes.labelsize": 11.0, "xtick.labelsize": 10.0,
        "ytick.labelsize": 10.0, "legend.fontsize": 9.0, "figure.titlesize": 12.0,
        "lines.linewidth": 1.6, "lines.markersize": 5.0, "axes.grid": True, "grid.alpha": 0.35,
        "grid.linewidth": 0.6, "legend.frameon": True, "legend.framealpha": 0.9,
    },
}
_SIZES_IN = {
    "paper": {
        "fitts": (PAPER_COLUMN_IN, 4.6), "two-part": (PAPER_COLUMN_IN, 4.4), "velocity": (PAPER_COLUMN_IN, 3.1), "activations": (PAPER_PAGE_IN, 3.9),
        "feedback": (PAPER_PAGE_IN, 4.2), "trajectory": (PAPER_COLUMN_IN, 4.7), "states": (PAPER_PAGE_IN, 3.9), "check-noise": (PAPER_COLUMN_IN, 4.7),
        "starts": (PAPER_PAGE_IN, 3.6), "starts-tasks": (PAPER_PAGE_IN, 3.0),
        "animation": (3.6, 4.6),
    },
    "notebook": {
        "fitts": (6.4, 5.6), "two-part": (6.4, 5.6), "velocity": (6.0, 5.4), "activations": (10.0, 6.2),
        "feedback": (11.0, 6.6), "trajectory": (6.4, 7.6), "states": (9.0, 6.6), "check-noise": (6.4, 7.6),
        "starts": (12.0, 6.4), "starts-tasks": (13.0, 5.2),
        "animation": (6.0, 7.0),
    },
}
"""Figure sizes (in) per style and kind; ``fitts``, ``two-part`` and ``velocity`` are per panel (one panel per mode, side by side);
``starts`` is the kind's figure of one run, ``starts-tasks`` its figure of several tasks."""


@dataclass(frozen=True)
class FigureStyle:
    """How figures look: ``name`` one of :data:`STYLES`; ``figsize`` (in) replaces every figure's own size."""

    name: str = "paper"
    figsize: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.name not in STYLES:
            raise ConfigError("--style", f"{self.name!r} is not one of {', '.join(STYLES)}")

    @property
    def paper(self) -> bool:
        return self.name == "paper"

    def context(self) -> AbstractContextManager:
        """The style's rcParams, for building and saving one figure (restored afterwards)."""
        return matplotlib.rc_context(_RC[self.name])

    def size(self, kind: str, panels: int = 1) -> tuple[float, float]:
        """The size (in) of a figure of ``kind`` with ``panels`` side-by-side panels."""
        if self.figsize is not None:
            return self.figsize
        width, height = _SIZES_IN[self.name][kind]
        return (width * panels, height)

    def font_points(self, key: str = "font.size") -> float:
        return float(_RC[self.name][key])


def parse_figsize(text: str) -> tuple[float, float]:
    """``W,H`` in inches, each within :data:`FIGSIZE_RANGE_IN`; a :class:`ConfigError` naming ``--figsize`` else."""
    parts = text.split(",")
    try:
        width, height = (float(part) for part in parts) if len(parts) == 2 else (math.nan, math.nan)
    except ValueError:
        width = height = math.nan
    if not (math.isfinite(width) and math.isfinite(height)):
        raise ConfigError("--figsize", f"{text!r} is not W,H in inches (two numbers, e.g. 3.5,2.8)")
    low, high = FIGSIZE_RANGE_IN
    if not (low <= width <= high and low <= height <= high):
        raise ConfigError("--figsize", f"{text!r} is out of range: width and height must each be {low:g} to {high:g} in")
    return (width, height)


def shades(colour: str, count: int, lightest: float = 0.55) -> list[str]:
    """``count`` shades of one role's colour, from the colour itself towards white (at most ``lightest``):
    several plans of one MPC run, several MPC repeats."""
    base = to_rgb(colour)
    mixes = [lightest * index / max(count - 1, 1) for index in range(count)]
    return [to_hex(tuple(channel + (1.0 - channel) * mix for channel in base)) for mix in mixes]


def radius_colours(radii) -> dict[float, str]:
    """A colour per target radius (m), smallest first from :data:`RADIUS_PALETTE` (cycling past five)."""
    ordered = sorted({round(float(radius), 9) for radius in radii})
    return {radius: RADIUS_PALETTE[index % len(RADIUS_PALETTE)] for index, radius in enumerate(ordered)}


def radius_colour(colours: dict[float, str], radius: float) -> str:
    return colours[level_key(radius)]


def level_key(value: float) -> float:
    """The key of a level (a distance or radius in m) in the level dictionaries: rounded to 1e-9 m, so that one
    task size computed two ways is one level."""
    return round(float(value), 9)


def level_colours(values, palette: tuple[str, ...] = ()) -> dict[float, str]:
    """A colour per distinct value, smallest first: from ``palette`` when it holds enough colours, else
    sampled evenly along :data:`SEQUENTIAL_MAP` (so many levels stay ordered rather than cycling)."""
    ordered = sorted({level_key(value) for value in values})
    if len(ordered) <= len(palette):
        return dict(zip(ordered, palette))
    colour_map = matplotlib.colormaps[SEQUENTIAL_MAP]
    low, high = SEQUENTIAL_SPAN
    positions = np.linspace(low, high, len(ordered)) if len(ordered) > 1 else [low]
    return {value: to_hex(colour_map(position)) for value, position in zip(ordered, positions)}


def sequential_map() -> ListedColormap:
    """:data:`SEQUENTIAL_MAP` cut to :data:`SEQUENTIAL_SPAN`: the colours of ordered levels placed by value, and their colour bar."""
    low, high = SEQUENTIAL_SPAN
    return ListedColormap(matplotlib.colormaps[SEQUENTIAL_MAP](np.linspace(low, high, 256)), name=f"{SEQUENTIAL_MAP}-levels")


def value_colours(values) -> dict[float, str]:
    """A colour per distinct value, placed by its value along :func:`sequential_map` (the smallest value at one end,
    the largest at the other): equal steps in value are equal steps in colour, so a colour bar of the real values
    (not of the levels' ranks) reads them."""
    ordered = sorted({level_key(value) for value in values})
    low, span = ordered[0], ordered[-1] - ordered[0]
    colour_map = sequential_map()
    return {value: to_hex(colour_map((value - low) / span if span > 0 else 0.0)) for value in ordered}


def level_sizes(values) -> dict[float, float]:
    """A marker size factor (of ``lines.markersize``) per distinct value, linear in the value across
    :data:`LEVEL_SIZE_SPAN`, smallest first; one value: 1."""
    ordered = sorted({level_key(value) for value in values})
    low, span = ordered[0], ordered[-1] - ordered[0]
    small, large = LEVEL_SIZE_SPAN
    return {value: (small + (large - small) * (value - low) / span if span > 0 else 1.0) for value in ordered}


def level_markers(values) -> dict[float, str]:
    """A marker shape per distinct value, smallest first, from :data:`LEVEL_MARKERS`."""
    ordered = sorted({level_key(value) for value in values})
    return {value: LEVEL_MARKERS[index % len(LEVEL_MARKERS)] for index, value in enumerate(ordered)}


# --- figure parts shared by every figure ---------------------------------------------------------


def displayable(text: str) -> str:
    """``text`` with any byte of a non-UTF-8 file name (held as a lone surrogate) shown as ``\\xNN``."""
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def new_figure(style: FigureStyle, kind: str, title: str | None, default_title: str, panels: int = 1) -> Figure:
    """An empty figure of ``kind``'s size (no pyplot); the title is ``title`` if given, else ``default_title``
    in the notebook style and none in the paper style (a paper's caption says it)."""
    figure = Figure(figsize=style.size(kind, panels), layout="constrained")
    text = title if title is not None else ("" if style.paper else default_title)
    if text:
        figure.suptitle(displayable(text))
    return figure


def settle(figure: Figure) -> None:
    """Draw ``figure`` once (inside its style's context, without rendering): its ticks and layout are made now,
    in the style, so it looks the same wherever it is drawn later (a notebook, ``savefig``); and an
    equal-aspect plane, which widens its limits when drawn, is laid out again with the ticks that adds."""
    figure.draw_without_rendering()


def grid(axes, style: FigureStyle) -> None:
    """A light grid in the notebook style; none in the paper style."""
    if not style.paper:
        axes.grid(True)


def ellipse_geometry(covariance) -> tuple[float, float, float]:
    """Width and height (m) and angle (degrees) of the 95 % ellipse of a 2-D normal distribution with
    ``covariance`` (m^2)."""
    values, vectors = np.linalg.eigh(np.asarray(covariance, dtype=float))
    values = np.clip(values, 0, None)
    angle = math.degrees(math.atan2(vectors[1, 1], vectors[0, 1]))
    return 2 * math.sqrt(CHI2_95_2DOF * values[1]), 2 * math.sqrt(CHI2_95_2DOF * values[0]), angle


def ellipse(centre, covariance, **properties) -> Ellipse:
    """The 95 % ellipse of a 2-D normal distribution with ``covariance`` (m^2) around ``centre`` (m), unfilled."""
    width, height, angle = ellipse_geometry(covariance)
    return Ellipse(centre, width, height, angle=angle, fill=False, **properties)


def _ellipse_handle(legend, orig_handle, xdescent, ydescent, width, height, fontsize) -> Ellipse:
    """An ellipse (or the target circle) in a legend is drawn as an ellipse, not as the default rectangle."""
    return Ellipse((width / 2 - xdescent, height / 2 - ydescent), 0.8 * width, 1.3 * height)


LEGEND_HANDLERS = {tuple: HandlerTuple(ndivide=None), Ellipse: HandlerPatch(patch_func=_ellipse_handle)}
"""A tuple entry draws its artists on top of each other; an ellipse entry is an ellipse."""


def wrapped(text: str, width_in: float, font_points: float) -> str:
    """``text`` broken into lines that fit ``width_in`` at ``font_points`` (DejaVu Sans: about 0.6 em a character)."""
    return textwrap.fill(text, max(20, int(width_in * 72 / (0.6 * font_points))))


def key_below(figure: Figure, axes, style: FigureStyle, note: str | None, columns: int = 2, entries=None, labels=None) -> None:
    """The legend under the axes (below its x label) and, under that, a caption-like ``note``; ``entries`` and
    ``labels`` replace the axes' own. Call it inside ``style.context()``."""
    rc = matplotlib.rcParams
    gap_pt = rc["xtick.major.size"] + rc["xtick.major.pad"] + rc["axes.labelpad"] + 3 + 1.25 * (
        style.font_points("xtick.labelsize") + style.font_points("axes.labelsize"))
    below = axes.transAxes + ScaledTranslation(0, -gap_pt / 72, figure.dpi_scale_trans)
    chosen = (entries, labels) if entries is not None else axes.get_legend_handles_labels()
    axes.legend(*chosen, loc="upper center", bbox_to_anchor=(0.5, 0), bbox_transform=below, ncols=columns, borderaxespad=0,
                handler_map=LEGEND_HANDLERS)
    if note:
        size = style.font_points("legend.fontsize") - 0.5
        figure.supxlabel(wrapped(note, figure.get_figwidth() - 0.1, size), fontsize=size, ha="left", x=0.02,
                         color="0.25", linespacing=1.2)


def legend_below_panels(figure: Figure, handles, columns: int) -> None:
    """One legend for all panels, under them."""
    figure.legend(handles=handles, loc="outside lower center", ncols=columns)
