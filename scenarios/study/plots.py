"""PNG figures of a study (matplotlib, Agg backend): the paper's Figs. 8–13 and the gains.

Figure kinds (``[[study.figures]]`` in a scenario):

- ``response``: the reference and each case's output over time; a tracking response
  (metrics kind ``tracking``) gets a second panel with each case's |error| on a log
  scale, where controllers whose outputs lie on top of each other differ;
- ``error``: each case's tracking error ``reference − output`` over the whole run, the
  y range set by the run after its start-up (``STARTUP_S``; the start-up peak is named
  in the panel), and a second panel on the cases' metrics window (the steady state);
- ``gains``: one panel per variable (rows) and case (columns), e.g. the gains a fuzzy
  scheduler puts in force, the y range again set after the start-up.

Axis labels carry the physical name and unit of the variable: the name from
``PROJECT_LABELS`` for the project's own FMUs, else from the FMU's description of the
variable; the unit from the model description (a ``[unit]`` in the description wins,
as for the PID gains whose FMI unit is "1"); lengths are drawn in mm or µm and
pressures in MPa as their size suggests. Each figure's title names the cases it shows
and the cases it was declared with that did not run or failed; its subtitle names the
master algorithm, its order, the communication step and the tolerance.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np

from ..model.case import Case
from ..scenariofile.loader import Figure

__all__ = ["plot_figure", "plot_all", "render_figure", "save_figure", "display_points",
           "column_units", "overrides_note", "plan_figures", "describe", "axis_label",
           "display_unit", "figure_title", "level_colors", "master_subtitle", "case_labels", "PROJECT_LABELS",
           "STARTUP_S", "PlannedFigure"]

Data = tuple[list[str], np.ndarray]

#: seconds after the start of a run that the y range of error and gain panels ignores
#: (the start-up transient: the sine reference starts at full speed from rest)
STARTUP_S = 0.5

#: short physical names of the project's own FMU variables, by (model name, variable);
#: their model descriptions say more ("piston position, 0 at mid-stroke, positive
#: extends") than an axis has room for
PROJECT_LABELS: dict[tuple[str, str], str] = {
    ("EhaPlant", "x"): "piston position",
    ("EhaPlant", "v"): "piston velocity",
    ("EhaPlant", "a"): "piston acceleration",
    ("EhaPlant", "p1"): "cap-side pressure",
    ("EhaPlant", "p2"): "rod-side pressure",
    ("EhaPlant", "pL"): "load pressure",
    ("EhaPlant", "q_pump"): "pump flow",
    ("EhaPlant", "F_friction"): "friction force",
    ("EhaPlant", "omega"): "pump speed",
    ("EhaPlant", "F_load"): "load force",
    ("Reference", "yd"): "reference position",
    ("Reference", "yd_dot"): "reference velocity",
    ("Reference", "yd_ddot"): "reference acceleration",
    ("Reference", "yd_dddot"): "reference jerk",
    **{(m, "omega"): "pump speed command"
       for m in ("PidController", "FuzzyPidController", "LfcController", "FlfcController")},
    **{(m, k): f"{what}-error gain" for m in ("LfcController", "FlfcController")
       for k, what in (("k1", "acceleration"), ("k2", "velocity"), ("k3", "position"))},
}

_MASTERS = {"gauss-seidel": "Gauss–Seidel", "jacobi": "Jacobi"}
_SUPERSCRIPTS = {"2": "²", "3": "³"}


# ----------------------------------------------------------------------------- labels

def pretty_unit(unit: str | None) -> str:
    """An FMI unit name as printed: ``m/s2`` -> ``m/s²``, ``N.s/m`` -> ``N·s/m``, ``1`` -> ``""``."""
    if not unit or unit == "1":
        return ""
    u = re.sub(r"(?<=[A-Za-z])([23])(?![0-9])", lambda m: _SUPERSCRIPTS[m.group(1)], unit)
    return u.replace(".", "·")


def _clean_description(text: str) -> tuple[str, str]:
    """(short name, unit in brackets or "") from a variable's description."""
    text = (text or "").split(";")[0]
    unit = ""
    m = re.search(r"\s*\[([^\]]+)\]", text)
    if m:
        unit = m.group(1)
        text = text[:m.start()] + text[m.end():]
    text = text.split(",")[0].strip()
    text = re.sub(r"\s+in force$", "", text)
    return text, unit


def describe(case: Case | None, column: str) -> tuple[str, str]:
    """(physical name with the variable's name, SI unit) of a recorded ``comp.var`` column.

    ``("piston position x", "m")`` for ``plant.x`` of the EhaPlant; the name from
    :data:`PROJECT_LABELS`, else the FMU's description; the unit from the model
    description, a ``[unit]`` in the description taking precedence. A column the case
    does not know gives ``(column, "")``.
    """
    comp, _, var = column.partition(".")
    c = case.components.get(comp) if case is not None else None
    v = c.fmu.variables.get(var) if c is not None else None
    if v is None:
        return column, ""
    name, bracket = _clean_description(v.description)
    name = PROJECT_LABELS.get((c.fmu.model_name, var), name)
    unit = bracket or (v.unit or "")
    return (f"{name} {var}" if name else column), unit


def column_units(case: Case | None, columns: Iterable[str]) -> dict[str, str]:
    """The SI unit of each recorded column (``"time"``: ``"s"``), as :func:`describe` gives
    it ("" when the model description gives none)."""
    return {c: "s" if c == "time" else describe(case, c)[1] for c in columns}


def display_unit(unit: str, peak: float, small: float = 1e-4) -> tuple[float, str]:
    """(factor, printed unit) to draw values of SI ``unit`` whose largest magnitude is ``peak``.

    Lengths in µm when ``peak`` is below ``small`` metres (0.1 mm; the error panels pass
    1 mm), else mm; velocities likewise in µm/s or mm/s; pressures in MPa (kPa below
    0.1 MPa); anything else as it is.
    """
    peak = abs(peak) if peak is not None and math.isfinite(peak) else 0.0
    if unit == "m":
        return (1e6, "µm") if peak < small else (1e3, "mm")
    if unit == "m/s":
        return (1e6, "µm/s") if peak < small else (1e3, "mm/s")
    if unit == "Pa":
        return (1e-3, "kPa") if peak < 1e5 else (1e-6, "MPa")
    return 1.0, pretty_unit(unit)


def axis_label(name: str, unit: str) -> str:
    """``name [unit]``, or the name alone for a dimensionless quantity."""
    return f"{name} [{unit}]" if unit else name


def case_labels(names: Iterable[str], cases: Mapping[str, Case],
                among: Iterable[str] | None = None) -> dict[str, str]:
    """Short legend labels: the levels of the factors that differ among ``among`` (default:
    ``names``), e.g. the controller; the case name when no factor differs."""
    names = list(names)
    pool = [cases[n] for n in (among if among is not None else names) if n in cases]
    keys = sorted({k for c in pool for k in c.factors})
    varying = [k for k in keys if len({c.factors.get(k) for c in pool}) > 1]
    out = {}
    for n in names:
        c = cases.get(n)
        if c is None or not varying or any(k not in c.factors for k in varying):
            out[n] = n
        else:
            out[n] = "/".join(c.factors[k] for k in varying)
    return out


def level_colors(cases: Mapping[str, Case], among: Iterable[str] | None = None) -> dict[str, str]:
    """Colours for the cases ``among`` (default: all), the same in every figure.

    The factor with the most levels among those cases names the colour (the controller in
    the paper's study): the n-th level of it in the scenario's order is ``C<n>``, so
    sine-LFC and step-LFC share one. {} (matplotlib's cycle) when the cases have no
    factors or two of them would get one colour.
    """
    pool = [cases[n] for n in (among if among is not None else cases) if n in cases]
    keys = sorted({k for c in pool for k in c.factors})
    if not keys:
        return {}
    key = max(keys, key=lambda k: (len({c.factors.get(k) for c in pool}), k))
    order: list[str] = []
    for c in cases.values():
        lv = c.factors.get(key)
        if lv is not None and lv not in order:
            order.append(lv)
    out = {c.name: f"C{order.index(c.factors[key]) % 10}" for c in pool if key in c.factors}
    if len(out) < len(pool) or len(set(out.values())) < len(out):
        return {}
    return out


# ----------------------------------------------------------------------------- titles

@dataclass(frozen=True)
class PlannedFigure:
    """A figure to draw: its declaration, the cases it shows and those it cannot."""

    spec: Figure
    shown: tuple[str, ...]
    missing: dict[str, str]          # case -> "not run" | "failed" | "no data"


def plan_figures(figures: Iterable[Figure], status: Mapping[str, str]) -> list[PlannedFigure]:
    """The figures that have at least one case that ran (``status[case] == "ok"``).

    A case absent from ``status`` did not run (``eha run --case``); a figure none of whose
    cases ran is left out.
    """
    out = []
    for f in figures:
        shown = tuple(c for c in f.cases if status.get(c) == "ok")
        if not shown:
            continue
        missing = {c: ("failed" if status.get(c) == "failed" else "not run")
                   for c in f.cases if c not in shown}
        out.append(PlannedFigure(f, shown, missing))
    return out


def figure_title(plan: PlannedFigure, cases: Mapping[str, Case]) -> str:
    """The declared title, then the cases shown and, in parentheses, those not run or failed."""
    labels = case_labels(plan.shown, cases, among=plan.spec.cases)
    title = f"{plan.spec.title or plan.spec.file} — {', '.join(labels[n] for n in plan.shown)}"
    gone = []
    for kind in ("not run", "failed", "no data"):
        names = [n for n, k in plan.missing.items() if k == kind]
        if names:
            gone.append(f"{kind}: {', '.join(names)}")
    if gone:
        title += f" ({'; '.join(gone)})"
    return title


def _fmt_tol(tol: float) -> str:
    mant, exp = f"{tol:.0e}".split("e")
    return f"{mant}e{int(exp)}" if mant != "1" else f"1e{int(exp)}"


def master_subtitle(cases: Iterable[Case], algorithm: str | None = None) -> str:
    """The master of the cases: algorithm (with its order for Gauss–Seidel), step, tolerance.

    ``algorithm`` is the run's override (``eha run --algorithm``), else each case's own.
    """
    parts = []
    for c in cases:
        alg = algorithm or c.algorithm
        text = f"{_MASTERS.get(alg, alg)} master"
        if alg == "gauss-seidel" and c.order:
            text += f" ({' → '.join(c.order)})"
        text += f", step {c.experiment.step * 1e3:g} ms"
        if c.experiment.tolerance is not None:
            text += f", tolerance {_fmt_tol(c.experiment.tolerance)}"
        if text not in parts:
            parts.append(text)
    return "; ".join(parts)


# ----------------------------------------------------------------------------- drawing

#: the most points a line is drawn with across its axes: twice the pixel columns of the
#: widest panel (8.5 in at 110 dpi, 935 px); a longer line is drawn thinned to the smallest
#: and largest value of each of this many equal runs of its samples (:func:`display_points`)
DISPLAY_BUCKETS = 2000

#: PNG compression level of the written figures (zlib 1: the same pixels as the default
#: 6, written in about half the time, files about a third larger)
PNG_COMPRESS_LEVEL = 1


def display_points(t: np.ndarray, y: np.ndarray, buckets: int = DISPLAY_BUCKETS
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The points of the line ``(t, y)`` to draw: all of them when there are at most
    ``2 * buckets``, else, of each of ``buckets`` equal runs of samples, the smallest and the
    largest value in their order (NaNs ignored), and the first and last sample.

    For display only: the drawn line has the envelope of the whole one at every pixel
    column (a run is narrower than a pixel), while the data, the metrics and the y ranges
    are computed from every sample.
    """
    n = len(y)
    if n <= 2 * buckets:
        return t, y
    size = -(-n // buckets)
    rows = -(-n // size)
    pad = np.full(rows * size, np.nan)
    pad[:n] = y
    pad = pad.reshape(rows, size)
    lo = np.argmin(np.where(np.isnan(pad), np.inf, pad), axis=1)
    hi = np.argmax(np.where(np.isnan(pad), -np.inf, pad), axis=1)
    base = np.arange(rows) * size
    idx = np.sort(np.stack([base + lo, base + hi], axis=1), axis=1).ravel()
    idx = np.unique(np.concatenate([[0], np.minimum(idx, n - 1), [n - 1]]))
    return t[idx], y[idx]


def _line(ax, t: np.ndarray, y: np.ndarray, *args, **kw):
    """``ax.plot`` of a line thinned for display (:func:`display_points`)."""
    return ax.plot(*display_points(t, y), *args, **kw)


def _title(ax, label: str, **kw) -> None:
    """``ax.set_title``; on a figure drawn once into a file (no pyplot window), placed at the
    top of the axes (y = 1), where matplotlib's automatic placement puts it: there the draw
    need not measure the y axis again for every title of every axes (an eighth of the
    drawing of the paper's figures; the same pixels: tests/test_plots.py). Called once the
    axes' y range is final. Where the y axis prints an offset or a power of ten above it,
    and in a pyplot window (where a zoom can make one appear), the title is placed
    automatically, above that text."""
    y = None
    if getattr(ax.figure.canvas, "manager", None) is None:
        axis = ax.yaxis
        fmt = axis.get_major_formatter()
        fmt.format_ticks(axis.get_majorticklocs())     # as the draw does: sets the offset
        y = None if fmt.get_offset() else 1.0
    ax.set_title(label, y=y, **kw)


def _inside(artist):
    """``artist`` (an inset, a legend placed inside its axes) left out of the constrained
    layout, which it cannot change (it lies within the axes: tests/test_plots.py), so that
    the layout does not measure it."""
    artist.set_in_layout(False)
    return artist


def _new_figure(figsize, pyplot: bool = False):
    """A figure with the constrained layout: a plain :class:`matplotlib.figure.Figure`
    (no pyplot state, no backend chosen: what the files are drawn on), or with ``pyplot``
    one that pyplot manages in the user's backend (``plt.show()`` shows it)."""
    if pyplot:
        import matplotlib.pyplot as plt
        return plt.figure(figsize=figsize, layout="constrained")
    from matplotlib.figure import Figure as MplFigure
    return MplFigure(figsize=figsize, layout="constrained")


def _window(t: np.ndarray, window) -> np.ndarray:
    if window is None:
        return np.ones(t.shape, dtype=bool)
    return (t >= window[0]) & (t <= window[1])


@dataclass
class _Clip:
    lo: float
    hi: float
    peak: float          # the start-up value of largest magnitude, off scale
    t_peak: float
    label: str


def _startup_limits(series: list[tuple[str, np.ndarray, np.ndarray]]) -> _Clip | None:
    """y limits from the part of each (label, t, y) after its start-up, when the start-up
    goes beyond them and the rest is not flat; None otherwise."""
    post, full = [], []
    for label, t, y in series:
        if len(t) == 0:
            continue
        m = t >= t[0] + STARTUP_S
        if m.any():
            post.append(y[m])
        full.append((label, t, y))
    if not post:
        return None
    lo = min(float(np.nanmin(p)) for p in post)
    hi = max(float(np.nanmax(p)) for p in post)
    span = hi - lo
    if not span > 1e-9 * max(abs(hi), abs(lo), 1e-300):
        return None                                   # flat after start-up: show it all
    lo, hi = lo - 0.08 * span, hi + 0.08 * span
    worst = None
    for label, t, y in full:
        out = (y < lo) | (y > hi)
        if out.any():
            i = int(np.nanargmax(np.where(out, np.abs(y), -np.inf)))
            if worst is None or abs(y[i]) > abs(worst[0]):
                worst = (float(y[i]), float(t[i]), label)
    if worst is None:
        return None
    return _Clip(lo, hi, *worst)


def _num(v: float) -> str:
    return f"{v:.0f}" if abs(v) >= 1000 else f"{v:.3g}"


def clip_note(clip: _Clip, unit: str) -> str:
    """The panel's note on a start-up that the y range leaves out."""
    where = f" ({clip.label})" if clip.label else ""
    return (f"off scale before {STARTUP_S:g} s: peak {_num(clip.peak)}"
            f"{' ' + unit if unit else ''} at {clip.t_peak:.2g} s{where}")


def _note_clip(ax, clip: _Clip, unit: str) -> None:
    ax.set_ylim(clip.lo, clip.hi)
    _title(ax, clip_note(clip, unit), loc="right", fontsize=7.5, color="0.35")


def _columns(cols: list[str], arr: np.ndarray, *names: str) -> list[np.ndarray]:
    return [arr[:, cols.index(n)] for n in names]


def _step_inset(ax, avail, cases, k: float, unit: str, drawn: dict[str, str]) -> bool:
    """A zoom on the final value of step responses (overshoot and settling), drawn inside
    ``ax``; False when the reference does not end at a step's final value."""
    lines, dev, t_in = [], 0.0, math.inf
    for name, (cols, arr) in avail:
        s = cases[name].metrics
        t, ref, y = _columns(cols, arr, "time", s.reference, s.output)
        final = float(ref[-1])
        amp = abs(final - float(y[0]))
        if not amp > 0 or not np.allclose(ref[len(ref) // 2:], final, rtol=0, atol=1e-12):
            return False                  # not a step: the reference moves in its 2nd half
        reached = np.nonzero(np.abs(y - final) <= 0.02 * amp)[0]     # enters the ±2 % band
        if not len(reached):
            continue
        i = int(reached[0])
        dev = max(dev, float(np.nanmax(np.abs(y[i:] - final))))
        t_in = min(t_in, float(t[i]))
        lines.append((t, y, final, amp, drawn[name]))
    if not lines or not math.isfinite(t_in):
        return False
    final, amp = lines[0][2], lines[0][3]
    d = max(1.25 * dev, 0.025 * amp)
    ins = _inside(ax.inset_axes([0.36, 0.1, 0.6, 0.55]))
    for t, y, _, _, color in lines:
        _line(ins, t, y * k, lw=1.2, color=color)
    ins.axhline(final * k, color="k", ls="--", lw=1.2)
    ins.axhspan((final - 0.02 * amp) * k, (final + 0.02 * amp) * k, color="0.85", alpha=0.5,
                lw=0)
    t_end = max(float(t[-1]) for t, *_ in lines)
    ins.set_xlim(max(t_in - 0.05 * (t_end - t_in), float(lines[0][0][0])), t_end)
    ins.set_ylim((final - d) * k, (final + d) * k)
    _title(ins, f"near the final value (grey: ±2 % band) [{unit}]", fontsize=8)
    ins.tick_params(labelsize=8)
    ins.grid(True, alpha=0.3)
    return True


def _draw_response(fig_spec, plan, cases, avail, labels, new, colors):
    first = cases[plan.shown[0]]
    spec = first.metrics
    ref_name, ref_unit = describe(first, spec.reference)
    out_name, out_unit = describe(first, spec.output)
    tracking = all(cases[n].metrics.kind == "tracking" for n, _ in avail)
    nrows = 2 if tracking else 1
    fig = new((8.5, 7.5 if tracking else 4.6))
    axes = fig.subplots(nrows, 1, squeeze=False, sharex=True,
                        gridspec_kw={"height_ratios": [1, 1.25][:nrows]})
    ax = axes[0, 0]
    peak = max(float(np.nanmax(np.abs(_columns(c, a, spec.output)[0]))) for _, (c, a) in avail)
    k, unit = display_unit(out_unit, peak)
    ref_drawn = False
    errs, drawn = [], {}
    for name, (cols, arr) in avail:
        s = cases[name].metrics
        t, ref, y = _columns(cols, arr, "time", s.reference, s.output)
        m = _window(t, fig_spec.window)
        if not ref_drawn:
            _line(ax, t[m], ref[m] * k, "k--", lw=1.4, label=ref_name, zorder=5)
            ref_drawn = True
        (line,) = _line(ax, t[m], y[m] * k, lw=1.3, label=labels[name], color=colors.get(name))
        drawn[name] = line.get_color()
        errs.append((name, t[m], np.abs(ref[m] - y[m])))
    ax.set_ylabel(axis_label(out_name, unit))
    if not tracking and _step_inset(ax, avail, cases, k, unit, drawn):
        _inside(ax.legend(loc="lower left", bbox_to_anchor=(0.08, 0.04), fontsize=9))
    else:
        _inside(ax.legend(loc="best", fontsize=9))
    if tracking:
        span = max(float(np.nanmax(y) - np.nanmin(y)) for _, (c, a) in avail
                   for y in _columns(c, a, spec.output))
        worst = max((float(np.nanmax(e[t >= t[0] + STARTUP_S])) for _, t, e in errs
                     if np.any(t >= t[0] + STARTUP_S)), default=math.inf)
        _title(ax, "response" + (" (the outputs lie on top of each other at this scale)"
                                 if worst < 0.01 * span else ""), fontsize=9, loc="left")
        ax2 = axes[1, 0]
        peak = max(float(np.nanmax(e)) for _, _, e in errs)
        k2, unit2 = display_unit(ref_unit or out_unit, peak, small=1e-3)
        floor = math.inf
        ax2.set_yscale("log")
        for name, t, e in errs:
            _line(ax2, t, np.where(e > 0, e * k2, np.nan), lw=0.9, label=labels[name],
                  color=colors.get(name))
            post = e[t >= t[0] + STARTUP_S] * k2 if len(t) else e
            if len(post) and np.any(post > 0):
                floor = min(floor, float(np.percentile(post[post > 0], 10)))
        if math.isfinite(floor):          # the zero crossings' dips end at the bottom,
            # at most five decades below the largest error
            floor = max(floor, peak * k2 * 1e-5) if peak > 0 else floor
            ax2.set_ylim(bottom=10 ** math.floor(math.log10(floor) - 0.5))
        windows = {cases[n].metrics.window for n, _ in avail}
        if len(windows) == 1 and None not in windows:
            w = next(iter(windows))
            ax2.axvspan(w[0], w[1], color="0.85", alpha=0.4, lw=0, label="metrics window")
        ref_var, out_var = spec.reference.partition(".")[2], spec.output.partition(".")[2]
        ax2.set_ylabel(axis_label(f"tracking error |{ref_var} − {out_var}|", unit2))
        _title(ax2, "tracking error, log scale (dips are the error's zero crossings)",
               fontsize=9, loc="left")
        _inside(ax2.legend(loc="upper right", fontsize=8, ncol=len(errs) + 1))
        ax2.grid(True, which="both", alpha=0.25)
    for a in axes[:, 0]:
        a.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    return fig, axes


def _draw_error(fig_spec, plan, cases, avail, labels, new, colors):
    first = cases[plan.shown[0]]
    spec = first.metrics
    _, unit_si = describe(first, spec.output)
    metric_windows = {cases[n].metrics.window for n, _ in avail}
    zoom = fig_spec.window is None and len(metric_windows) == 1 and None not in metric_windows
    windows = [fig_spec.window] + ([next(iter(metric_windows))] if zoom else [])
    fig = new((8.5, 7.8 if zoom else 4.6))
    axes = fig.subplots(len(windows), 1, squeeze=False)
    ref_var, out_var = spec.reference.partition(".")[2], spec.output.partition(".")[2]
    for p, (ax, win) in enumerate(zip(axes[:, 0], windows)):
        series = []
        for name, (cols, arr) in avail:
            s = cases[name].metrics
            t, ref, y = _columns(cols, arr, "time", s.reference, s.output)
            m = _window(t, win)
            series.append((labels[name], t[m], ref[m] - y[m], colors.get(name)))
        from_start = win is None or win[0] <= min(float(t[0]) for _, t, *_ in series if len(t))
        clip = _startup_limits([x[:3] for x in series]) if from_start else None
        if clip is not None:
            peak = max(abs(clip.lo), abs(clip.hi))
        else:
            peak = max(float(np.nanmax(np.abs(e))) for _, _, e, _ in series if len(e))
        k, unit = display_unit(unit_si, peak, small=1e-3)
        for label, t, e, color in series:
            _line(ax, t, e * k, lw=1.1, label=label, color=color)
        ax.axhline(0.0, color="0.5", lw=0.6)
        if clip is not None:
            _note_clip(ax, _Clip(clip.lo * k, clip.hi * k, clip.peak * k, clip.t_peak,
                                 clip.label if len(series) > 1 else ""), unit)
        ax.set_ylabel(axis_label(f"tracking error {ref_var} − {out_var}", unit))
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
        _inside(ax.legend(loc="lower right" if clip is not None else "best", fontsize=9))
        if zoom:
            _title(ax, "whole run" if p == 0 else
                   f"steady state, t in [{win[0]:g}, {win[1]:g}] s (the metrics window)",
                   fontsize=9, loc="left")
            if p == 0:
                w = windows[1]
                ax.axvspan(w[0], w[1], color="0.85", alpha=0.4, lw=0)
    return fig, axes


def _draw_gains(fig_spec, plan, cases, avail, labels, new, colors):
    nv, nc = len(fig_spec.variables), len(avail)
    fig = new((max(4.8 * nc, 8.5), 2.3 * nv + 1.0))
    axes = fig.subplots(nv, nc, squeeze=False, sharex="col")
    for j, (name, (cols, arr)) in enumerate(avail):
        t = arr[:, cols.index("time")]
        m = _window(t, fig_spec.window)
        for i, var in enumerate(fig_spec.variables):
            ax = axes[i][j]
            vname, unit = describe(cases[name], var)
            shown_unit = pretty_unit(unit) if unit != "1" else ""
            if var in cols:
                y = arr[:, cols.index(var)]
                _line(ax, t[m], y[m], lw=1.0)
                ax.ticklabel_format(axis="y", useOffset=False)
                clip = (_startup_limits([("", t[m], y[m])])
                        if fig_spec.window is None else None)
                if clip is not None:
                    _note_clip(ax, clip, shown_unit)
            else:
                ax.text(0.5, 0.5, "not recorded", ha="center", va="center",
                        transform=ax.transAxes)
            ax.grid(True, alpha=0.3)
            if j == 0:
                ax.set_ylabel(axis_label(vname, shown_unit), fontsize=9)
            if i == 0:
                _title(ax, name, fontsize=10, loc="left")
        axes[-1][j].set_xlabel("time [s]")
    return fig, axes


def overrides_note(overrides: Mapping[str, object] | None) -> str:
    """The subtitle's note on a run's overrides: ``overrides: plant.m_p = 24, ...`` ("" for
    none)."""
    if not overrides:
        return ""
    return "overrides: " + ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                                     for k, v in overrides.items())


def render_figure(fig_spec: Figure, cases: dict[str, Case],
                  data: Callable[[str], Data | None], *,
                  status: Mapping[str, str] | None = None, algorithm: str | None = None,
                  pyplot: bool = False, note: str = ""):
    """The matplotlib figure of ``fig_spec`` (not saved), None when none of its cases ran.

    ``status`` maps a case to ``"ok"`` or ``"failed"`` (a case absent did not run); by
    default a case with data is ok. ``algorithm`` is the run's master override. ``pyplot``:
    a figure of pyplot's (shown by ``plt.show()``, closed by ``plt.close``), else a plain
    :class:`matplotlib.figure.Figure` that belongs to no backend (what the files are
    drawn on). ``note`` ends the subtitle (:func:`overrides_note`).
    """
    if status is None:
        status = {c: "ok" for c in fig_spec.cases if c in cases and data(c) is not None}
    plans = plan_figures([fig_spec], status)
    if not plans:
        return None
    plan = plans[0]
    got = {c: data(c) for c in plan.shown}
    avail = [(c, d) for c, d in got.items() if d is not None]
    if not avail:
        return None
    if len(avail) < len(got):                    # "ok" but its CSV is gone
        plan = PlannedFigure(fig_spec, tuple(c for c, _ in avail),
                             {**plan.missing, **{c: "no data" for c, d in got.items() if d is None}})
    labels = case_labels([n for n, _ in avail], cases, among=fig_spec.cases)
    draw = {"response": _draw_response, "error": _draw_error}.get(fig_spec.kind, _draw_gains)
    colors = level_colors(cases, among=fig_spec.cases)
    fig, axes = draw(fig_spec, plan, cases, avail, labels,
                     lambda size: _new_figure(size, pyplot), colors)
    sub = master_subtitle([cases[n] for n, _ in avail], algorithm) + (f"; {note}" if note else "")
    fig.suptitle(f"{figure_title(plan, cases)}\n{sub}", fontsize=11)
    return fig


#: the resolution of the written figures
DPI = 110


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` (from :func:`render_figure`) as a PNG at :data:`DPI` to ``path``.

    A figure of no pyplot window (``render_figure(pyplot=False)``, what ``eha run`` draws)
    is laid out once and drawn once, on an Agg canvas: matplotlib's ``savefig`` of a
    figure with a layout engine first draws the whole figure with the rendering switched
    off, to run the layout, then draws it again (the same pixels: tests/test_plots.py,
    test_one_layout_one_draw_gives_the_pixels_of_savefig). The paper's eight figures,
    drawn and saved in one process, take 2.7-2.9 s against 3.5 s with ``savefig``
    (measured side by side; benchmarks/bench_figures.py measures the drawing on one
    process against several, not this). A pyplot figure is saved by ``savefig``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pil = {"compress_level": PNG_COMPRESS_LEVEL}
    if getattr(fig.canvas, "manager", None) is not None:
        fig.savefig(path, dpi=DPI, pil_kwargs=pil)     # a pyplot figure: its own canvas
        return path
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    canvas, dpi = fig.canvas, fig.dpi
    fig.set_dpi(DPI)
    try:
        # the draw runs the constrained layout first, on this canvas's renderer
        FigureCanvasAgg(fig).print_png(path, pil_kwargs=pil)
    finally:
        fig.set_canvas(canvas)
        fig.set_dpi(dpi)
    return path


def plot_figure(fig_spec: Figure, cases: dict[str, Case], data: Callable[[str], Data | None],
                path: Path, *, status: Mapping[str, str] | None = None,
                algorithm: str | None = None) -> Path | None:
    """Draw one figure to ``path`` (:func:`render_figure`); None when none of its cases ran."""
    fig = render_figure(fig_spec, cases, data, status=status, algorithm=algorithm)
    if fig is None:
        return None
    return save_figure(fig, path)


def plot_all(figures, cases: dict[str, Case], data: Callable[[str], Data | None],
             out_dir: Path, *, status: Mapping[str, str] | None = None,
             algorithm: str | None = None) -> list[Path]:
    """Draw every figure of a study that has a case that ran into ``out_dir``; returns the
    files written."""
    written = []
    for f in figures:
        p = plot_figure(f, cases, data, Path(out_dir) / f.file, status=status,
                        algorithm=algorithm)
        if p is not None:
            written.append(p)
    return written
