"""Plotly figures and the margins table of the dashboard, drawn from analysis results.

Every figure takes ``curves``: design method -> per-configuration analyses (objects with ``name``,
``theta``, ``freq_hz``, ``L``, ``S``, ``T``, ``U`` and the scalar margins). The first method is
the active design (solid lines); further methods are baselines (dashed, dotted). Within a method
the configurations are shaded light to dark by their inertia ``theta``, as in the paper's figures.

What is sent is drawn at screen resolution: a trace with more samples than
:data:`SCREEN_COLUMNS` columns can show goes as the first, last, smallest and largest sample of each
column (:func:`decimate`), so a resonance's peak stays where it is; the bundled data (200 lines)
goes whole. docs/speed.md says what a redraw costs and why.
"""

from __future__ import annotations

import base64
import functools
import json
import math
import re
from typing import Any, Mapping, Sequence

import numpy as np
import plotly.io as pio
from plotly.colors import sample_colorscale
from plotly.subplots import make_subplots

from fjrtune.solver.specs import Spec

from .markup import literal

EFFECTIVE_LOOP = "effective loop"
SISO_LOOP = "SISO loop"
# The design's own loop when it was made on the effective plant (other joints closed): already an
# effective loop, with the other joints as they were when it was designed.
DESIGN_LOOP = "design loop (effective plant)"
# Colour scale and line style per design method.
METHOD_STYLE: dict[str, tuple[str, str]] = {
    "fjrtune": ("Blues", "solid"),
    "model": ("Oranges", "dash"),
    "heuristic": ("Greens", "dot"),
    # the Coupled tab's two loops of one controller (draw_coupled_nyquist)
    EFFECTIVE_LOOP: ("Purples", "solid"),
    SISO_LOOP: ("Greys", "dot"),
    DESIGN_LOOP: ("Greens", "dot"),
}
_FALLBACK_STYLE = ("Greys", "solid")
# theta is the configuration's inertia seen by the joint, M(q)[j, j] (docs/formats.md)
THETA_UNIT = "kg m²"
_BOUND = dict(color="crimson", width=2, dash="longdash")
_LAYOUT = dict(
    margin=dict(l=60, r=20, t=34, b=50),
    legend=dict(orientation="h", yanchor="top", y=-0.08, x=0, font=dict(size=10)),
    font=dict(size=12),
    uirevision="keep",  # keep the user's zoom across updates
)


@functools.lru_cache(maxsize=8)
def _subplot_layout_json(rows: int, row_heights: tuple[float, ...] | None, spacing: float) -> str:
    """The axes layout of a one-column subplot grid (plotly's own make_subplots), as JSON."""
    fig = make_subplots(rows=rows, cols=1, shared_xaxes=True, vertical_spacing=spacing, row_heights=list(row_heights) if row_heights else None)
    return json.dumps(fig.to_dict()["layout"])


def _axis(kind: str, row: int) -> str:
    return kind + ("" if row == 1 else str(row))


_TEMPLATE: dict | None = None


def _template() -> dict:
    """The plotly_white template as a plain dict of JSON types (plotly.js takes templates as
    objects), made once; :func:`_plain` passes it through as it is (~800 entries per figure)."""
    global _TEMPLATE
    if _TEMPLATE is None:
        _TEMPLATE = _plain(pio.templates["plotly_white"].to_plotly_json())
    return _TEMPLATE


class Figure:
    """A plotly figure as the plain trace and layout dicts it is drawn from, written to JSON directly.

    What viser sends to the page is ``to_json()``. plotly's own Figure validates and deep-copies
    every property and converts arrays through narwhals: the dashboard's four figures took 33 ms
    to build and write on each slider step, this 6 ms. The JSON is plotly's: numeric arrays as
    base64 typed arrays (``{"dtype": "f8", "bdata": ...}``, which the page's plotly.js reads),
    non-finite numbers as null (tests/test_app_plots.py compares it with plotly's).
    """

    def __init__(self, data: list[dict], layout: dict) -> None:
        self.data = data
        self.layout = layout

    def to_dict(self) -> dict:
        """``{"data": traces, "layout": layout}``, the arrays as given."""
        return {"data": self.data, "layout": self.layout}

    def to_json(self) -> str:
        """The figure as plotly.js takes it."""
        return json.dumps(_plain(self.to_dict()), separators=(",", ":"), allow_nan=False)


def _plain(value: Any) -> Any:
    """``value`` with JSON types only: float arrays as base64 typed arrays, other arrays as lists,
    numpy scalars as Python ones, NaN and infinities as None."""
    if isinstance(value, dict):
        if value is _TEMPLATE:
            return value
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and value.ndim == 1:
            return {"dtype": "f8", "bdata": base64.b64encode(value.astype("<f8", copy=False).tobytes()).decode("ascii")}
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _figure(traces: list[dict], layout: dict) -> Figure:
    full = {**_LAYOUT, **layout, "template": _template()}
    for key, axis in full.items():
        if _AXIS_KEY.match(key) and isinstance(axis, dict):
            # plotly's default ("hide past div") measures every tick label's box on each redraw to
            # hide those past the plot's edge, a quarter of a Bode plot's redraw in the page; with
            # these margins no label reaches the edge (the figures are pixel-identical either way)
            axis.setdefault("ticklabeloverflow", "allow")
    return Figure(traces, full)


_AXIS_KEY = re.compile(r"^[xy]axis\d*$")
# Columns a trace is drawn at: about the plot area's width in pixels at the plots panel's width
# (780 px, gui_layout.PLOT_PANEL_WIDTH_PX), half a pixel or less wider without the 3D arm.
SCREEN_COLUMNS = 640


def decimate(x: np.ndarray, ys: Sequence[np.ndarray], columns: int = SCREEN_COLUMNS, log_x: bool = True,
             keep: Sequence[int] = ()) -> np.ndarray:
    """The indices of the samples to draw of a line over ``x`` (increasing) at ``columns`` columns.

    Each column of equal width in ``x`` (in ``log10(x)`` with ``log_x``) keeps its first and last
    sample and those of the smallest and largest value of every array in ``ys`` (the M4 rule: the
    line drawn through them covers the same pixels, and every extreme, a resonance's peak among
    them, keeps its value and its frequency). Non-finite values (gaps) and the indices in ``keep``
    are kept too. Lines of at most ``2 * columns`` samples are kept whole (a smooth line keeps
    about two samples a column).

    Returns
    -------
    ndarray of int
        Increasing indices into ``x``.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    if n <= 2 * columns:
        return np.arange(n)
    pos = np.log10(x) if log_x else x
    lo, hi = pos[0], pos[-1]
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return np.arange(n)
    col = np.clip(((pos - lo) / (hi - lo) * columns).astype(int), 0, columns - 1)
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])  # x increases: a column's samples are contiguous
    ends = np.r_[starts[1:], n] - 1
    picked = [starts, ends, np.asarray(keep, dtype=int)]
    seg = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, n]))
    for y in ys:
        y = np.asarray(y, dtype=float)
        finite = np.isfinite(y)
        picked.append(np.flatnonzero(~finite))
        for reduce, fill in ((np.minimum, np.inf), (np.maximum, -np.inf)):
            v = np.where(finite, y, fill)
            extreme = reduce.reduceat(v, starts)
            hits = np.flatnonzero((v == extreme[seg]) & finite)
            picked.append(hits[np.r_[True, seg[hits][1:] != seg[hits][:-1]]] if hits.size else hits)  # the first per column
    return np.unique(np.concatenate(picked))


def _line(x: np.ndarray, y: np.ndarray) -> dict:
    """``x`` and ``y`` of a trace over frequency ``x``, at screen resolution (:func:`decimate`)."""
    k = decimate(x, [y])
    return dict(x=x, y=y) if k.size == len(x) else dict(x=x[k], y=y[k])


def _title(text: str) -> dict:
    return dict(text=text, x=0.01, y=0.995, font=dict(size=13))


def _hline(y: float, row: int) -> dict:
    return dict(type="line", xref=f"{_axis('x', row)} domain", x0=0, x1=1, yref=_axis("y", row), y0=y, y1=y, line=dict(color="gray", width=1))


def shades(thetas: Sequence[float | None], scale: str) -> list[str]:
    """One colour per configuration, light (smallest theta) to dark (largest theta).

    Configurations without theta are ordered by position. Inertias span decades, so the shade
    follows the rank, which keeps neighbours distinguishable.
    """
    return list(_shades(tuple(thetas), scale))


@functools.lru_cache(maxsize=64)
def _shades(thetas: tuple[float | None, ...], scale: str) -> tuple[str, ...]:
    # the same few configurations on every redraw; plotly's sampling costs 3 ms a call
    n = len(thetas)
    if n == 0:
        return ()
    keys = [t if t is not None else float(i) for i, t in enumerate(thetas)]
    order = np.argsort(np.argsort(np.asarray(keys, dtype=float), kind="stable"), kind="stable")
    pos = 0.35 + 0.65 * (order / max(n - 1, 1))
    return tuple(sample_colorscale(scale, list(pos)))


def _style(method: str) -> tuple[str, str]:
    return METHOD_STYLE.get(method, _FALLBACK_STYLE)


def _label(method: str, a: Any) -> str:
    theta = "" if a.theta is None else f" (θ = {a.theta:.3g} {THETA_UNIT})"
    return f"{literal(method)}: {literal(a.name)}{theta}"  # plotly reads tags in legend text


def _on_row(trace: dict, row: int) -> dict:
    """A trace dict placed on subplot ``row`` of a one-column ``make_subplots`` figure.

    Adding plain dicts in one ``add_traces`` call is several times faster than ``add_trace``
    with ``row=`` per trace, which matters for a redraw on every slider step.
    """
    suffix = "" if row == 1 else str(row)
    return {"type": "scatter", **trace, "xaxis": "x" + suffix, "yaxis": "y" + suffix}


def _config_lines(curves: Mapping[str, Sequence[Any]]):
    """(analysis, line properties) for every configuration of every method: the method's colour
    scale shaded by theta and its dash, the legend label and group."""
    for method, analyses in curves.items():
        scale, dash = _style(method)
        for a, color in zip(analyses, shades([a.theta for a in analyses], scale)):
            yield a, dict(mode="lines", line=dict(color=color, dash=dash, width=1.6), name=_label(method, a), legendgroup=f"{method}/{a.name}")


def _db(x: np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.maximum(np.abs(x), 1e-300))


def draw_loop_bode(curves: Mapping[str, Sequence[Any]], title: str = "", quantity: str = "L") -> Figure:
    """Bode plot (magnitude in dB, phase in deg) of L for every configuration and method."""
    layout = json.loads(_subplot_layout_json(2, (0.6, 0.4), 0.06))
    traces = []
    for a, common in _config_lines(curves):
        traces.append(_on_row(dict(common, **_line(a.freq_hz, _db(a.L))), 1))
        traces.append(_on_row(dict(common, **_line(a.freq_hz, np.degrees(np.unwrap(np.angle(a.L)))), showlegend=False), 2))
    layout["shapes"] = [_hline(0.0, 1), _hline(-180.0, 2)]
    layout["xaxis"].update(type="log")
    layout["xaxis2"].update(type="log", title=dict(text="frequency [Hz]"))
    layout["yaxis"].update(title=dict(text=f"|{quantity}| [dB]"))
    layout["yaxis2"].update(title=dict(text=f"∠{quantity} [deg]"))
    layout["title"] = _title(title or "Open loop L = G C")
    return _figure(traces, layout)


def draw_frf_bode(frf: Any, title: str = "") -> Figure:
    """Bode plot of the measured FRFs G themselves (shown before there is any design)."""
    from types import SimpleNamespace

    configs = [SimpleNamespace(name=c.name, theta=c.theta, freq_hz=c.freq_hz, L=c.response) for c in frf.configs]
    return draw_loop_bode({"data": configs}, title or "FRF data G", quantity="G")


def draw_closed_loop(curves: Mapping[str, Sequence[Any]], spec: Spec, zeta_rad_s: float | None, title: str = "") -> Figure:
    """|S|, |T| and |U| for every configuration with the bounds 1/|W_S|, 1/|W_T|, 1/|W_U|."""
    layout = json.loads(_subplot_layout_json(3, None, 0.05))
    f_all = [a.freq_hz for analyses in curves.values() for a in analyses]
    f = np.logspace(math.log10(min(x[0] for x in f_all)), math.log10(max(x[-1] for x in f_all)), 200) if f_all else np.logspace(-1, 2, 200)
    w = 2 * np.pi * f
    traces = []
    for a, common in _config_lines(curves):
        for row, values in enumerate((a.S, a.T, a.U), start=1):
            traces.append(_on_row(dict(common, **_line(a.freq_hz, _db(values)), showlegend=row == 1), row))
    if zeta_rad_s is not None and zeta_rad_s > 0:
        traces.append(_on_row(dict(x=f, y=_db(1.0 / spec.w_s(zeta_rad_s, w)), mode="lines", line=_BOUND, name="1/|W_S|"), 1))
    traces.append(_on_row(dict(x=f, y=_db(1.0 / spec.w_t(w)), mode="lines", line=_BOUND, name="1/|W_T|"), 2))
    if spec.alpha > 0:
        traces.append(_on_row(dict(x=f, y=_db(1.0 / spec.w_u(w)), mode="lines", line=_BOUND,
                                   name=f"1/|W_U| (α = {spec.alpha:.3g} rad/Nm)"), 3))
    # U = C S maps the position error (rad) to the drive's torque (Nm)
    for row, label in ((1, "|S| [dB]"), (2, "|T| [dB]"), (3, "|U| [dB re 1 Nm/rad]")):
        layout[_axis("xaxis", row)].update(type="log")
        layout[_axis("yaxis", row)].update(title=dict(text=label))
    layout["xaxis3"].update(title=dict(text="frequency [Hz]"))
    layout["title"] = _title(title or "Closed loop S, T, U and their bounds")
    return _figure(traces, layout)


def draw_nyquist(curves: Mapping[str, Sequence[Any]], spec: Spec, title: str = "") -> Figure:
    """Nyquist curves of L with the margin circle (centre -sigma, radius r_m) and -1 marked."""
    phi = np.linspace(0, 2 * np.pi, 181)
    traces = [
        dict(
            type="scatter", x=-spec.sigma + spec.r_m * np.cos(phi), y=spec.r_m * np.sin(phi), mode="lines", line=_BOUND,
            fill="toself", fillcolor="rgba(220,20,60,0.08)", name=f"margin circle (σ={spec.sigma:.3g}, r_m={spec.r_m:.3g})",
        )
    ]
    for a, common in _config_lines(curves):
        L = np.asarray(a.L)
        # the point nearest -1 (the modulus margin's) is kept with each column's extremes
        distance = np.abs(1.0 + L)
        nearest = [int(np.argmin(np.where(np.isfinite(distance), distance, np.inf)))] if L.size else []
        k = decimate(a.freq_hz, [L.real, L.imag], keep=nearest)
        traces.append(dict(common, type="scatter", x=L.real[k], y=L.imag[k]))
    traces.append(dict(type="scatter", x=[-1.0], y=[0.0], mode="markers", marker=dict(symbol="x", size=12, color="black"), name="-1"))
    reach = spec.sigma + spec.r_m
    layout = dict(
        xaxis=dict(range=[-reach - 1.0, 1.5], title=dict(text="Re L"), zeroline=True),
        yaxis=dict(range=[-reach - 0.5, reach + 0.5], title=dict(text="Im L"), zeroline=True, scaleanchor="x", scaleratio=1),
        title=_title(title or "Nyquist of L"),
    )
    return _figure(traces, layout)


def draw_coupled_nyquist(effective: Sequence[Any], siso: Sequence[Any], spec: Spec, title: str = "",
                         siso_label: str = SISO_LOOP) -> Figure:
    """One joint's controller on its effective plant (the other loops closed, per configuration of
    the matrix data) over the same controller on the data it was designed on, with the margin circle.

    Parameters
    ----------
    effective : sequence of ConfigAnalysis
        L_eff = g_eff C per configuration of the matrix data (``CoupledCheck.configs[i].loops[j]``).
    siso : sequence of ConfigAnalysis
        L = G C on the data the design was made on (empty when the joint has no design in the tab).
    siso_label : str
        Its legend: ``SISO_LOOP`` for the joint's own FRF, ``DESIGN_LOOP`` for a design made on the
        effective plant (then the two curves differ only where the other joints moved since).
    """
    curves = {EFFECTIVE_LOOP: list(effective)}
    if siso:
        curves[siso_label] = list(siso)
    return draw_nyquist(curves, spec, title or "Nyquist of the effective loop")


def zeta_axis_range(zetas: Sequence[float]) -> list[float] | None:
    """The y range of the zeta history: the values with a margin of at least 2 % of their size.

    plotly would fit the axis to the data: a search whose iterations differ in the fifth digit
    (3.1411 to 3.1412) then looks like a climb. Changes below 2 % of zeta show as the flat line
    they are. None without finite values (plotly's own range)."""
    finite = [float(z) for z in zetas if z is not None and math.isfinite(z)]
    if not finite:
        return None
    lo, hi = min(finite), max(finite)
    pad = max(0.1 * (hi - lo), 0.02 * max(abs(lo), abs(hi)), 1e-6)
    return [lo - pad, hi + pad]


def draw_zeta_history(history: Sequence[Any], title: str = "") -> Figure:
    """The sensitivity crossover zeta (rad/s) after every convex iteration."""
    zetas = [r.zeta_rad_s for r in history]
    status = [str(getattr(r, "status", "")) for r in history]
    trace = dict(
        type="scatter", x=list(range(len(zetas))), y=zetas, mode="lines+markers", text=status,
        hovertemplate="iteration %{x}<br>ζ = %{y:.4g} rad/s<br>%{text}<extra></extra>", name="ζ",
    )
    yaxis = dict(title=dict(text="ζ [rad/s]"), tickformat=".3~g")
    y_range = zeta_axis_range(zetas)
    if y_range is not None:
        yaxis["range"] = y_range
    layout = dict(
        xaxis=dict(title=dict(text="iteration"), dtick=1 if len(zetas) <= 20 else None),
        yaxis=yaxis,
        showlegend=False,
        title=_title(title or "ζ per iteration"),
    )
    return _figure([trace], layout)


def draw_controller_bode(design: Any, title: str = "") -> Figure:
    """Bode plot of the controller itself: the continuous design C(s) over the data's band and the
    drive's discrete controller C(z) up to its Nyquist frequency (where the two part: Tustin's
    frequency warping and the gain factor that brings C(z) back inside the spec).

    ``design`` is a solver ``Design`` (``controller``, ``discrete``, ``discrete_method``,
    ``discrete_gain_factor``, ``frf``); None draws empty axes."""
    layout = json.loads(_subplot_layout_json(2, (0.6, 0.4), 0.06))
    traces = []
    if design is not None:
        f_data = np.concatenate([c.freq_hz for c in design.frf.configs])
        f_lo, f_hi = float(np.min(f_data)) / 3.0, float(np.max(f_data))
        curves = [("C(s), as designed", design.controller, f_hi, dict(color="#1f4e9c", width=2, dash="solid"))]
        if design.discrete is not None and design.discrete.ts_s:
            f_nyq = 0.5 / design.discrete.ts_s
            factor = getattr(design, "discrete_gain_factor", 1.0)
            gain = "" if factor == 1.0 else f", gain × {factor:.3g}"
            name = f"C(z), the drive's ({literal(design.discrete_method)} at {1.0 / design.discrete.ts_s:.4g} Hz{gain})"
            curves.append((name, design.discrete, f_nyq * 0.999, dict(color="#d9730d", width=2, dash="dash")))
        for name, controller, f_end, line in curves:
            f = np.logspace(math.log10(f_lo), math.log10(max(f_end, f_lo * 1.01)), 400)
            with np.errstate(all="ignore"):
                c = controller.evaluate(2 * np.pi * f)
            common = dict(mode="lines", line=line, name=name, legendgroup=name)
            traces.append(_on_row(dict(common, x=f, y=_db(c)), 1))
            traces.append(_on_row(dict(common, x=f, y=np.degrees(np.unwrap(np.angle(c))), showlegend=False), 2))
    layout["xaxis"].update(type="log")
    layout["xaxis2"].update(type="log", title=dict(text="frequency [Hz]"))
    # C maps the position error e = r - y (rad) to the torque command u (Nm)
    layout["yaxis"].update(title=dict(text="|C| [dB re 1 Nm/rad]"))
    layout["yaxis2"].update(title=dict(text="∠C [deg]"))
    layout["title"] = _title(title or "Controller C")
    return _figure(traces, layout)


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "NO"
    value = float(value)
    if not math.isfinite(value):
        return "∞" if value > 0 else "–"
    return f"{value:.{digits}g}"


def _fmt_hz(value: Any) -> str:
    """A frequency of the table; 0 Hz (w -> 0, where the stiffness of a loop may be least) is DC."""
    if value is not None and float(value) == 0.0:
        return "DC"
    return _fmt(value)


def crossovers(a: Any) -> list[tuple[float, float]]:
    """(frequency in Hz, phase margin in deg) at every crossing of |L| = 1, lowest first.

    The phase margin at a crossing is the phase rotation that puts L on -1 there, signed as
    python-control signs it: the phase at the crossing plus 180 deg, wrapped to [-180, 180). A
    negative one means the phase there lies past -180 deg."""
    L, f = np.asarray(a.L), np.asarray(a.freq_hz, dtype=float)
    with np.errstate(all="ignore"):
        logmag = np.log(np.abs(L))
    ok = np.isfinite(logmag)
    if ok.sum() < 2:
        return []
    L, f, logmag = L[ok], f[ok], logmag[ok]
    phase = np.unwrap(np.angle(L))
    d = logmag
    idx = np.flatnonzero(np.sign(d[:-1]) * np.sign(d[1:]) < 0)
    frac = d[idx] / (d[idx] - d[idx + 1])
    logf = np.log(f)
    f_c = np.exp(logf[idx] + frac * (logf[idx + 1] - logf[idx]))
    pm = np.remainder(np.degrees(phase[idx] + frac * (phase[idx + 1] - phase[idx])), 360.0) - 180.0
    return [(float(x), float(y)) for x, y in zip(f_c, pm)]


def main_phase_margin(a: Any) -> tuple[float | None, list[tuple[float, float]]]:
    """The phase margin at the loop's crossover f_c (``a.crossover_hz``: where |L| first falls
    through 1, the table's f_c column) and the other crossings of |L| = 1 (Hz, deg).

    The analysis's ``phase_margin_deg`` is the one with the smallest magnitude over all
    crossings, which on a loop whose resonance lifts |L| above 1 again can be a negative margin
    of a stable loop: the table shows the crossover's and lists the others."""
    points = crossovers(a)
    if not points:
        pm = getattr(a, "phase_margin_deg", None)
        return pm, []
    f_c = getattr(a, "crossover_hz", None)
    k = 0 if f_c is None else int(np.argmin([abs(math.log(f / f_c)) for f, _ in points]))
    return points[k][1], points[:k] + points[k + 1:]


TABLE_COLUMNS = (
    ("method", None),
    ("configuration", None),
    (f"θ [{THETA_UNIT}]", "theta"),
    ("GM", "gain_margin"),
    ("PM [deg]", "phase_margin_deg"),
    ("mod. margin", "modulus_margin"),
    ("circle dist.", "circle_distance"),
    ("max|S|", "peak_s"),
    ("max|T|", "peak_t"),
    # U = C S: torque per rad of position error
    ("max|U| [Nm/rad]", "peak_u"),
    ("BW [Hz]", "bandwidth_hz"),
    ("f_c [Hz]", "crossover_hz"),
    # the dynamic stiffness reached, min 1/|G S| (the data's input per output unit), and where
    ("K min [Nm/rad]", "min_stiffness"),
    ("K at [Hz]", "stiffness_freq_hz"),
    ("stable", "stable"),
)
_CELL_FORMAT = {"stiffness_freq_hz": _fmt_hz}
# The Coupled tab's loops are the drive's discrete controllers (what the whole-arm check closes).
COUPLED_CAPTION = ("The drive's discrete controller C(z), as the whole-arm check closes it. The Margins tab shows "
                   "the continuous design C(s): its margins differ a little (Tustin's warping, the gain factor).")
_CELL = "padding:2px 3px;text-align:right"
PM_NOTE = ("PM is the phase margin at f_c, where |L| first falls through 1. Other crossings of |L| = 1 are "
           "listed here: a negative PM at one of them on a stable loop (stable = yes, by the Nyquist test) means "
           "the phase there is past -180° while the curve passes around -1 without encircling it; that much more "
           "phase lead at that frequency would put L on -1. The Nyquist plot and the modulus margin show how close it comes.")


def _pm_cell(a: Any, marker: str) -> tuple[str, str | None]:
    """The PM cell (the crossover's margin, marked when the loop crosses |L| = 1 elsewhere too)
    and the note line of those other crossings."""
    pm, others = main_phase_margin(a)
    if not others:
        return _fmt(pm), None
    where = ", ".join(f"{_fmt(f)} Hz (PM {_fmt(p)}°)" for f, p in others)
    return f"{_fmt(pm)}<sup>{marker}</sup>", f"<sup>{marker}</sup> {literal(a.name)}: |L| = 1 also at {where}"


def margins_table_html(curves: Mapping[str, Sequence[Any]], zetas: Mapping[str, float | None] | None = None,
                       element_id: str = "fjrtune-margins", caption: str | None = None) -> str:
    """An HTML table of achieved margins, peaks, bandwidth and dynamic stiffness per configuration
    and method (``element_id``: the id of its ``div``, one per page).

    ``caption`` (plain text, escaped) says which controller the rows are; None: the Coupled tab's
    :data:`COUPLED_CAPTION` when every row is one of its loops, else none. The PM column is the
    margin at the crossover f_c; other crossings of |L| = 1 are listed under the table with a note
    on what a negative one on a stable loop means (:data:`PM_NOTE`)."""
    if caption is None and curves and set(curves) <= {EFFECTIVE_LOOP, SISO_LOOP, DESIGN_LOOP}:
        caption = COUPLED_CAPTION
    head = "".join(f"<th style='{_CELL};vertical-align:bottom'>{literal(c)}</th>" for c, _ in TABLE_COLUMNS)
    pm_col = [attr for _, attr in TABLE_COLUMNS].index("phase_margin_deg")
    rows, notes = [], []
    for method, analyses in curves.items():
        for a in analyses:
            cells = [literal(method), literal(a.name)] + [_CELL_FORMAT.get(attr, _fmt)(getattr(a, attr, None))
                                                          for _, attr in TABLE_COLUMNS[2:]]
            if getattr(a, "L", None) is not None:
                cells[pm_col], note = _pm_cell(a, str(len(notes) + 1))
                if note:
                    notes.append(note)
            bad = getattr(a, "stable", True) is False
            style = " style='color:#b00020'" if bad else ""
            rows.append("<tr" + style + ">" + "".join(f"<td style='{_CELL};white-space:nowrap'>{c}</td>" for c in cells) + "</tr>")
    zeta_line = ""
    if zetas:
        parts = [f"{literal(m)}: ζ = {_fmt(z, 4)} rad/s" for m, z in zetas.items() if z is not None]
        zeta_line = "<p style='margin:4px 0'>" + " · ".join(parts) + "</p>"
    caption_line = f"<p class='fjrtune-caption' style='margin:4px 0'>{literal(caption)}</p>" if caption else ""
    note_block = ""
    if notes:
        note_block = ("<div class='fjrtune-pm-notes' style='margin:4px 0'>" + "<br>".join(notes)
                      + f"<p style='margin:4px 0;color:#555'>{literal(PM_NOTE)}</p></div>")
    return (
        f"<div id='{element_id}' style='font-size:11px;overflow-x:auto'>" + caption_line + zeta_line
        + "<table style='border-collapse:collapse;width:100%'><thead><tr style='border-bottom:1px solid #999'>" + head
        + "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>" + note_block + "</div>"
    )


# The Schedule tab's frequencies: this many, log-spaced from half the lowest configuration's zeta
# to twice the highest one's (where the schedule moves the loop's crossover, and above it).
SCHEDULE_FREQS = 4
SCHEDULE_THETAS = 121  # points of each |C| curve over the verified theta range


def _theta_grid(lo: float, hi: float, n: int) -> np.ndarray:
    """``n`` thetas from ``lo`` to ``hi``: geometric when both are positive (the inertias span
    decades), else even."""
    return np.geomspace(lo, hi, n) if lo > 0 and hi > lo else np.linspace(lo, hi, n)


def schedule_freqs_hz(zetas_rad_s: Sequence[float]) -> np.ndarray:
    """The Schedule tab's frequencies (Hz, 3 significant digits) for the configurations' zetas."""
    z = np.asarray([v for v in zetas_rad_s if v is not None and np.isfinite(v) and v > 0], dtype=float)
    if z.size == 0:
        return np.zeros(0)
    f = np.geomspace(0.5 * z.min(), 2.0 * z.max(), SCHEDULE_FREQS) / (2 * np.pi)
    return np.array([float(f"{v:.3g}") for v in f])


def draw_schedule(scheduled: Any, title: str = "") -> Figure:
    """|C(j w; theta)| against theta over the schedule's verified range, at a few frequencies
    (:func:`schedule_freqs_hz`), the measured configurations marked, the fixed design's |C| at the
    same frequencies dashed beside them.

    ``scheduled`` is a ``ScheduledDesign`` (None, or one without a schedule, draws empty axes)."""
    traces: list[dict] = []
    controller = None if scheduled is None else scheduled.result.controller
    if controller is not None:
        r = scheduled.result
        thetas = np.array([c.theta for c in scheduled.fixed.frf.configs], dtype=float)
        lo, hi = controller.theta_range
        grid = _theta_grid(lo, hi, SCHEDULE_THETAS)
        f_hz = schedule_freqs_hz(r.zetas)
        omega = 2 * np.pi * f_hz
        with np.errstate(all="ignore"):
            mag = np.array([_db(controller.at(t).evaluate(omega)) for t in grid])  # (theta, frequency)
            at_configs = np.array([_db(controller.at(t).evaluate(omega)) for t in thetas])
            fixed = _db(scheduled.fixed.controller.evaluate(omega))
        colours = sample_colorscale("Viridis", list(np.linspace(0.0, 0.85, max(len(f_hz), 2))))
        for k, f in enumerate(f_hz):
            name = f"{f:.3g} Hz"
            line = dict(color=colours[k], width=2)
            traces.append(dict(type="scatter", mode="lines", x=grid, y=mag[:, k], line=line, name=f"|C| at {name}",
                               legendgroup=name))
            traces.append(dict(type="scatter", mode="markers", x=thetas, y=at_configs[:, k], legendgroup=name,
                               marker=dict(color=colours[k], size=8, symbol="circle"), showlegend=k == 0,
                               name="measured configurations", text=[c.name for c in scheduled.fixed.frf.configs]))
            traces.append(dict(type="scatter", mode="lines", x=[lo, hi], y=[fixed[k], fixed[k]], legendgroup=name,
                               line=dict(color=colours[k], width=1, dash="dash"), showlegend=k == 0,
                               name="fixed design"))
    else:
        # one empty trace: plotly then draws the axes as a figure (an empty figure reads as not drawn yet)
        traces.append(dict(type="scatter", mode="lines", x=[], y=[], name="", showlegend=False))
    layout: dict = {
        "xaxis": dict(title=dict(text=f"θ [{THETA_UNIT}] (verified range)"),
                      type="log" if controller is not None and controller.theta_range[0] > 0 else "linear"),
        "yaxis": dict(title=dict(text="|C(jω; θ)| [dB re 1 Nm/rad]")),
        "title": _title(title or ("Schedule: |C| against θ" if controller is not None
                                  else "Schedule: off (choose affine or quadratic in the Controller folder)")),
    }
    return _figure(traces, layout)


def schedule_table_html(scheduled: Any, element_id: str = "fjrtune-schedule") -> str:
    """The Schedule tab's table: each configuration's theta and zeta (fixed design, designed alone,
    scheduled), the verified theta range and the worst ratio to the alone design.

    Each zeta cell carries its value in ``data-zeta`` (full precision: what the browser tests read)."""
    if scheduled is None:
        return f"<div id='{element_id}'><p>Schedule off: one fixed controller for every configuration.</p></div>"
    r = scheduled.result
    if r.controller is None:
        return (f"<div id='{element_id}'><p><b>No schedule found:</b> {literal(r.diagnosis or 'no reason given')}. "
                "The fixed design is shown.</p></div>")
    lo, hi = r.controller.theta_range
    head = "".join(f"<th style='{_CELL}'>{literal(h)}</th>" for h in
                   ("configuration", f"θ [{THETA_UNIT}]", "ζ fixed", "ζ alone", "ζ scheduled", "scheduled / fixed"))
    rows = []
    for cfg, z, zf, za in zip(scheduled.fixed.frf.configs, r.zetas, r.fixed_zetas, r.alone_zetas):
        cells = [literal(cfg.name), _fmt(cfg.theta, 4)]
        cells += [f"<span class='fjrtune-zeta-{kind}' data-zeta='{float(v)!r}'>{_fmt(v, 4)}</span>"
                  for kind, v in (("fixed", zf), ("alone", za), ("scheduled", z))]
        cells.append(_fmt(z / zf if zf else None, 3))
        rows.append("<tr>" + "".join(f"<td style='{_CELL};white-space:nowrap'>{c}</td>" for c in cells) + "</tr>")
    summary = (f"<p style='margin:4px 0'>{literal(scheduled.fixed.options.method)}, degree {r.controller.degree} in θ · "
               f"verified for θ from <span class='fjrtune-theta-lo'>{_fmt(lo, 4)}</span> to "
               f"<span class='fjrtune-theta-hi'>{_fmt(hi, 4)}</span> {THETA_UNIT} · worst ζ / alone = {_fmt(r.ratio, 3)} · "
               f"ζ in rad/s</p>")
    return (f"<div id='{element_id}' style='font-size:11px;overflow-x:auto'>" + summary
            + "<table style='border-collapse:collapse;width:100%'><thead><tr style='border-bottom:1px solid #999'>" + head
            + "</tr></thead><tbody>" + "".join(rows) + "</tbody></table></div>")
