"""The study's figures: labels, units, titles, subtitles and which figures are drawn.

Synthetic cases and result arrays (no FMU is run); the figures are checked through the
matplotlib objects :func:`render_figure` returns, not their pixels (but one test compares
the pixels of two ways of saving a figure).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from scenarios.model.case import (Case, Component, Experiment, FmuInfo, MetricsSpec,
                                  Variable)
from scenarios.scenariofile.loader import Figure
from scenarios.study import plots
from scenarios.study.plots import (axis_label, case_labels, describe, display_unit,
                                   figure_title, master_subtitle, plan_figures, plot_all,
                                   pretty_unit, render_figure)
from scenarios.study.report import build_summary, format_tables

from tests.test_report import scenario as report_scenario, outcomes as report_outcomes


def _var(name, causality, unit, description):
    return Variable(name, 0, "Real", causality, "continuous", None, unit, description)


PLANT = FmuInfo(Path("EhaPlant.fmu"), "EhaPlant", "EhaPlant", "{p}", {
    "x": _var("x", "output", "m", "piston position, 0 at mid-stroke, positive extends"),
    "p1": _var("p1", "output", "Pa", "cap-side chamber pressure (gauge)"),
})
REF = FmuInfo(Path("Reference.fmu"), "Reference", "Reference", "{r}", {
    "yd": _var("yd", "output", "m", "reference position")})
FPID = FmuInfo(Path("FuzzyPidController.fmu"), "FuzzyPidController", "FuzzyPidController",
               "{c}", {"Kp": _var("Kp", "output", "1", "proportional gain in force [V/mm]; "
                                  "gains in the PID's unit convention: error in mm")})
FLFC = FmuInfo(Path("FlfcController.fmu"), "FlfcController", "FlfcController", "{f}", {
    "k2": _var("k2", "output", "1/s2", "error-dynamics gain on the velocity error, in force")})
OTHER = FmuInfo(Path("Motor.fmu"), "Motor", "Motor", "{m}", {
    "theta": _var("theta", "output", "rad", "motor shaft angle, positive clockwise"),
    "n": _var("n", "output", None, "")})


def _case(signal, controller, ctl_fmu=FPID, algorithm="gauss-seidel", stop=20.0):
    comps = {"controller": Component("controller", ctl_fmu, {}, {}, ()),
             "plant": Component("plant", PLANT, {}, {}, ()),
             "reference": Component("reference", REF, {}, {}, ())}
    kind, window = ("tracking", (10.0, 20.0)) if signal == "sine" else ("step", None)
    return Case(f"{signal}-{controller}", {"signal": signal, "controller": controller},
                Experiment(0.0, stop, 1e-3, 1e-8), algorithm,
                ("controller", "plant", "reference"), comps, (),
                MetricsSpec(kind, "reference.yd", "plant.x", window))


CASES = {c.name: c for c in [_case("sine", k, FLFC if "LFC" in k else FPID)
                             for k in ("PID", "FPID", "LFC", "FLFC")]
         + [_case("step", "FLFC", FLFC, stop=2.0)]}
FIG11 = Figure("fig11.png", "response", ("sine-PID", "sine-FPID", "sine-LFC", "sine-FLFC"),
               "Fig. 11: sine tracking")
FIG12 = Figure("fig12.png", "error", ("sine-PID", "sine-FPID"), "Fig. 12: tracking error")
FIG13 = Figure("fig13.png", "error", ("sine-LFC", "sine-FLFC"), "Fig. 13: tracking error")
GAINS = Figure("gains.png", "gains", ("step-FLFC", "sine-FLFC"), "FLFC: gains",
               variables=("controller.k2",))


def _data(name):
    """A sine reference and an output lagging it by a controller-dependent error (m), with a
    start-up spike of 100 µm before 0.1 s; gains with a start-up peak."""
    t = np.arange(0.0, 20.0 + 5e-4, 1e-2)
    yd = 0.005 * np.sin(2 * np.pi * 0.1 * t)
    amp = {"PID": 16e-6, "FPID": 15e-6, "LFC": 2e-6, "FLFC": 0.5e-6}[name.split("-")[1]]
    e = np.where(t < 0.1, 1e-4, amp * np.sin(2 * np.pi * 0.1 * t - 1.0))
    k2 = np.where(t < 0.05, 11000.0, 3000 + 1000 * np.sin(2 * np.pi * 0.2 * t) ** 2)
    return ["time", "reference.yd", "plant.x", "controller.k2"], np.column_stack(
        [t, yd, yd - e, k2])


def test_units_are_printed_as_an_engineer_writes_them():
    assert pretty_unit("m/s2") == "m/s²" and pretty_unit("1/s3") == "1/s³"
    assert pretty_unit("m3/(s.Pa)") == "m³/(s·Pa)" and pretty_unit("N.s/m") == "N·s/m"
    assert pretty_unit("1") == "" and pretty_unit(None) == ""
    assert display_unit("m", 0.01) == (1e3, "mm")
    assert display_unit("m", 2e-5) == (1e6, "µm")           # below 0.1 mm
    assert display_unit("m", 1.6e-4) == (1e3, "mm")
    assert display_unit("m", 1.6e-4, small=1e-3) == (1e6, "µm")   # the error panels
    assert display_unit("Pa", 1.2e6) == (1e-6, "MPa") and display_unit("Pa", 5e4)[1] == "kPa"
    assert display_unit("1/s2", 4000) == (1.0, "1/s²")


def test_labels_name_the_physical_quantity_and_its_unit():
    case = CASES["sine-FPID"]
    name, unit = describe(case, "plant.x")
    assert (name, unit) == ("piston position x", "m")
    assert axis_label(name, display_unit(unit, 0.005)[1]) == "piston position x [mm]"
    assert describe(case, "plant.p1") == ("cap-side pressure p1", "Pa")
    assert describe(case, "reference.yd") == ("reference position yd", "m")
    # the unit in the description's brackets wins over the FMI unit "1"
    assert describe(case, "controller.Kp") == ("proportional gain Kp", "V/mm")
    assert describe(CASES["sine-FLFC"], "controller.k2") == ("velocity-error gain k2", "1/s2")
    # an FMU that is not the project's: its own description, shortened
    other = Case("m", {}, Experiment(0, 1, 0.1), "jacobi", (),
                 {"motor": Component("motor", OTHER, {}, {}, ())}, (), None)
    assert describe(other, "motor.theta") == ("motor shaft angle theta", "rad")
    assert describe(other, "motor.n") == ("motor.n", "")
    assert describe(other, "nothing.here") == ("nothing.here", "")
    assert axis_label("ratio", "") == "ratio"


def test_figures_and_titles_follow_the_cases_that_ran():
    figs = [FIG11, FIG12, FIG13, GAINS]
    status = {"sine-LFC": "ok", "sine-FLFC": "ok"}            # eha run --case sine-LFC sine-FLFC
    plans = {p.spec.file: p for p in plan_figures(figs, status)}
    assert set(plans) == {"fig11.png", "fig13.png", "gains.png"}     # fig12: none of its cases
    t11 = figure_title(plans["fig11.png"], CASES)
    assert t11 == "Fig. 11: sine tracking — LFC, FLFC (not run: sine-PID, sine-FPID)"
    assert figure_title(plans["fig13.png"], CASES) == "Fig. 13: tracking error — LFC, FLFC"
    assert figure_title(plans["gains.png"], CASES) == "FLFC: gains — sine (not run: step-FLFC)"
    plans = plan_figures(figs, {**status, "sine-PID": "failed", "sine-FPID": "ok"})
    t11 = figure_title(plans[0], CASES)
    assert t11 == "Fig. 11: sine tracking — FPID, LFC, FLFC (failed: sine-PID)"
    # the legend: the factor that differs among the figure's cases
    assert case_labels(["sine-LFC"], CASES, among=FIG11.cases) == {"sine-LFC": "LFC"}
    assert case_labels(["sine-LFC"], CASES) == {"sine-LFC": "sine-LFC"}
    # one colour per controller in every figure
    assert plots.level_colors(CASES, among=FIG11.cases) == {
        "sine-PID": "C0", "sine-FPID": "C1", "sine-LFC": "C2", "sine-FLFC": "C3"}
    assert plots.level_colors(CASES, among=FIG13.cases) == {"sine-LFC": "C2", "sine-FLFC": "C3"}
    # both FLFC: the factor that differs (the signal) names the colour
    assert plots.level_colors(CASES, among=GAINS.cases) == {"step-FLFC": "C1", "sine-FLFC": "C0"}


def test_subtitle_names_the_master():
    cases = [CASES["sine-LFC"], CASES["sine-FLFC"]]
    assert master_subtitle(cases) == ("Gauss–Seidel master (controller → plant → reference), "
                                      "step 1 ms, tolerance 1e-8")
    assert master_subtitle(cases, "jacobi") == "Jacobi master, step 1 ms, tolerance 1e-8"
    mixed = [CASES["sine-LFC"], _case("sine", "X", algorithm="jacobi")]
    assert master_subtitle(mixed).count("master") == 2


def test_startup_peak_is_left_out_of_the_y_range_and_named():
    t = np.linspace(0, 10, 1001)
    y = np.sin(t) + np.where(t < 0.2, 50.0, 0.0)
    clip = plots._startup_limits([("LFC", t, y)])
    assert clip is not None and clip.hi < 1.5 and clip.lo > -1.5
    assert clip.peak == pytest.approx(50.0, abs=1) and clip.t_peak < 0.2 and clip.label == "LFC"
    assert plots.clip_note(clip, "µm").startswith("off scale before 0.5 s: peak 50")
    assert plots._startup_limits([("", t, np.sin(t))]) is None           # nothing off scale
    flat = np.where(t < 0.3, 5.0, 1.0)                                  # a step's gain
    assert plots._startup_limits([("", t, flat)]) is None


def test_rendered_figures_carry_the_labels(tmp_path):
    import matplotlib.pyplot as plt
    status = {"sine-LFC": "ok", "sine-FLFC": "ok"}
    fig = render_figure(FIG11, CASES, _data, status=status, algorithm="jacobi")
    try:
        top, err = fig.axes[:2]
        assert top.get_ylabel() == "piston position x [mm]"
        assert err.get_yscale() == "log" and err.get_ylabel() == "tracking error |yd − x| [µm]"
        assert [t.get_text() for t in top.get_legend().get_texts()] == [
            "reference position yd", "LFC", "FLFC"]
        assert [ln.get_color() for ln in err.get_lines()] == ["C2", "C3"]
        assert "on top of each other" in top.get_title(loc="left")     # 2 µm on 10 mm
        sup = fig._suptitle.get_text()
        assert "not run: sine-PID, sine-FPID" in sup and "Jacobi master" in sup
    finally:
        plt.close(fig)
    fig = render_figure(FIG13, CASES, _data, status=status)
    try:
        whole, steady = fig.axes[:2]
        assert whole.get_ylabel() == steady.get_ylabel() == "tracking error yd − x [µm]"
        lo, hi = whole.get_ylim()
        assert -3 < lo < 0 < hi < 3                  # the 100 µm start-up is off scale
        assert "off scale before 0.5 s: peak 100 µm at" in whole.get_title(loc="right")
        assert steady.get_xlim()[0] >= 9.0
    finally:
        plt.close(fig)
    fig = render_figure(GAINS, CASES, _data, status=status)
    try:
        (ax,) = fig.axes
        assert ax.get_ylabel() == "velocity-error gain k2 [1/s²]"
        assert ax.get_ylim()[1] < 5000 and "peak 11000 1/s² at 0 s" in ax.get_title(loc="right")
    finally:
        plt.close(fig)
    written = plot_all([FIG11, FIG12, GAINS], CASES, _data, tmp_path, status=status)
    assert [p.name for p in written] == ["fig11.png", "gains.png"]
    assert all(p.stat().st_size > 10_000 for p in written)


def test_eta_table_omits_the_pairs_whose_cases_did_not_run():
    sc = report_scenario()
    only_flfc = {k: v for k, v in report_outcomes().items() if k == "sine-FLFC"}
    text = format_tables(build_summary(sc, only_flfc, master="gauss-seidel", wall_time_s=1.0))
    assert "η FLFC-PID" not in text and "Performance ratios" not in text
    assert "η not computed, its cases did not run: FLFC-PID." in text
    outs = report_outcomes()
    outs["sine-PID"].status = "failed"
    text = format_tables(build_summary(sc, outs, master="gauss-seidel", wall_time_s=1.0))
    assert "η FLFC-PID" in text and "failed (sine-PID)" in text and "did not run" not in text
    text = format_tables(build_summary(sc, report_outcomes(), master="gauss-seidel",
                                       wall_time_s=1.0))
    assert "η FLFC-PID" in text and "97.5" in text and "did not run" not in text


def test_step_response_has_an_inset_on_the_final_value():
    import matplotlib.pyplot as plt
    t = np.arange(0.0, 2.0 + 5e-4, 1e-3)
    yd = np.full_like(t, 0.010)
    x = 0.010 * (1 - np.exp(-t / 0.05) * np.cos(t / 0.05))       # 6.7 % overshoot
    cases = {**CASES, "step-LFC": _case("step", "LFC", FLFC, stop=2.0)}
    fig = render_figure(Figure("f.png", "response", ("step-LFC", "step-FLFC"), "Fig. 10"), cases,
                        lambda n: (["time", "reference.yd", "plant.x"],
                                   np.column_stack([t, yd, x if n == "step-LFC" else
                                                    0.010 * (1 - np.exp(-t / 0.03))])))
    try:
        (main,) = fig.axes
        (inset,) = main.child_axes
        assert main.get_ylabel() == "piston position x [mm]"
        lo, hi = inset.get_ylim()
        over = (x.max() - 0.010) * 1e3
        assert 10 - 1.5 * over < lo < 10 - over < 10 + over < hi < 10 + 1.5 * over   # zoomed
        assert [ln.get_color() for ln in inset.get_lines()[:2]] == ["C2", "C3"]
        assert "Fig. 10 — LFC, FLFC" in fig._suptitle.get_text()
    finally:
        plt.close(fig)


def test_lines_are_thinned_for_display_only_keeping_their_envelope():
    t = np.arange(0.0, 20.0 + 5e-4, 1e-3)                      # 20001 samples
    rng = np.random.default_rng(3)
    y = np.sin(t) + 1e-3 * rng.standard_normal(t.size)
    y[7777] = 5.0                                               # a one-sample spike
    y[100:140] = np.nan                                         # a gap
    tt, yy = plots.display_points(t, y, buckets=500)
    assert len(tt) <= 2 * 500 + 2 and tt[0] == t[0] and tt[-1] == t[-1]
    assert np.all(np.diff(tt) > 0)                              # in time order
    assert np.nanmax(yy) == 5.0 and np.nanmin(yy) == np.nanmin(y)
    # every run of samples keeps its smallest and largest value: the envelope per pixel
    size = -(-t.size // 500)
    for k in range(0, t.size, size):
        seg = y[k:k + size]
        if np.all(np.isnan(seg)):
            continue
        inside = yy[(tt >= t[k]) & (tt <= t[min(k + size, t.size) - 1])]
        assert np.nanmax(inside) == np.nanmax(seg) and np.nanmin(inside) == np.nanmin(seg)
    short = np.arange(1000.0)
    a, b = plots.display_points(short, short, buckets=500)
    assert a is short and b is short                            # short lines as they are


def test_figures_belong_to_no_backend_unless_asked(tmp_path):
    import matplotlib.pyplot as plt
    fig = render_figure(FIG11, CASES, _data)
    assert not plt.fignum_exists(getattr(fig, "number", -1))   # no pyplot state
    assert plots.save_figure(fig, tmp_path / "f.png").stat().st_size > 10_000
    fig = render_figure(FIG11, CASES, _data, pyplot=True)
    try:
        assert plt.fignum_exists(fig.number)
    finally:
        plt.close(fig)


def test_one_layout_one_draw_gives_the_pixels_of_savefig(tmp_path):
    # save_figure runs the constrained layout in the draw itself; matplotlib's savefig
    # first draws the figure with rendering off to lay it out: the pixels are the same
    import matplotlib.image as mi
    fig = render_figure(FIG13, CASES, _data)
    fig.savefig(tmp_path / "savefig.png", dpi=plots.DPI)
    ours = plots.save_figure(render_figure(FIG13, CASES, _data), tmp_path / "ours.png")
    a, b = mi.imread(tmp_path / "savefig.png"), mi.imread(ours)
    assert a.shape == b.shape and a.shape[1] == round(8.5 * plots.DPI)
    assert np.array_equal(a, b)


def test_drawing_processes_share_the_jobs_and_a_failed_one_is_redone(tmp_path):
    import os
    import time
    from scenarios.study.output import _in_parallel
    parent = os.getpid()

    def job(i):
        def run():
            if os.getpid() != parent and i % 2:
                raise RuntimeError("fails in the child")        # drawn again in the parent
            if os.getpid() == parent:
                time.sleep(0.05)                                # the child takes some too
            (tmp_path / f"{i}-{os.getpid()}").write_text("")
        return run

    _in_parallel([job(i) for i in range(6)], 2, costs=[1, 1, 1, 5, 1, 1])
    done = [p.name.split("-") for p in tmp_path.iterdir()]
    assert sorted(int(i) for i, _ in done) == list(range(6))    # each job once
    assert {int(i) for i, pid in done if int(pid) != parent} <= {0, 2, 4}


def test_no_drawing_process_is_forked_while_another_thread_runs(tmp_path, monkeypatch):
    # as in a Jupyter kernel: a forked child of a threaded process can deadlock, so the
    # jobs and the eager figures are drawn here, one after another
    import os
    import threading
    from scenarios.study.output import FigureWriter, _in_parallel

    def no_fork():
        raise AssertionError("forked while another thread runs")

    monkeypatch.setattr(os, "fork", no_fork)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        ran = []
        _in_parallel([lambda i=i: ran.append((i, os.getpid())) for i in range(4)], 2)
        assert sorted(ran) == [(i, os.getpid()) for i in range(4)]
        w = FigureWriter([FIG13], CASES, CASES, tmp_path, _data, eager=True)
        w._import.join()                           # matplotlib imported: it would fork now
        for name in FIG13.cases:
            w.case_done(name, "ok")
        assert w.finish(parallel=2) == [tmp_path / FIG13.file]
        assert (tmp_path / FIG13.file).stat().st_size > 10_000
    finally:
        stop.set()
        other.join()


def _step_figure():
    t = np.arange(0.0, 2.0 + 5e-4, 1e-3)
    cases = {**CASES, "step-LFC": _case("step", "LFC", FLFC, stop=2.0)}
    spec = Figure("f.png", "response", ("step-LFC", "step-FLFC"), "Fig. 10")
    return spec, cases, lambda n: (["time", "reference.yd", "plant.x"], np.column_stack(
        [t, np.full_like(t, 0.010), 0.010 * (1 - np.exp(-t / (0.05 if n == "step-LFC" else 0.03)))]))


def _pixels(fig, path):
    import matplotlib.image as mi
    return mi.imread(plots.save_figure(fig, path))


def test_titles_placed_at_the_top_are_where_matplotlib_would_put_them(tmp_path, monkeypatch):
    # _title gives the titles' y (the top of the axes) so that the draw does not measure the
    # y axis for each title: the pixels are those of matplotlib's automatic placement
    drawn = {}
    for auto in (False, True):
        if auto:
            monkeypatch.setattr(plots, "_title", lambda ax, label, **kw: ax.set_title(label, **kw))
        for spec, cases, data in [(FIG11, CASES, _data), (FIG13, CASES, _data),
                                  (GAINS, CASES, _data), _step_figure()]:
            fig = render_figure(spec, cases, data)
            drawn.setdefault(spec.file, []).append(_pixels(fig, tmp_path / f"{auto}-{spec.file}"))
    for name, (ours, theirs) in drawn.items():
        assert np.array_equal(ours, theirs), name


def test_a_title_rises_above_the_offset_text_of_its_y_axis(monkeypatch):
    # gains of about 3e-7: the y axis prints "1e-7" above it, where the left title would be
    def tiny(name):
        cols, arr = _data(name)
        arr = arr.copy()
        arr[:, 3] *= 1e-10
        return cols, arr

    def overlap(fig):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        FigureCanvasAgg(fig).draw()
        ax = fig.axes[0]
        offset = ax.yaxis.offsetText
        assert offset.get_text()                             # the axis prints an offset
        r = fig.canvas.get_renderer()
        return ax._left_title.get_window_extent(r).overlaps(offset.get_window_extent(r))

    assert not overlap(render_figure(GAINS, CASES, tiny))
    # the test can fail: a title put at the top regardless would cover the offset text
    monkeypatch.setattr(plots, "_title", lambda ax, label, **kw: ax.set_title(label, y=1.0, **kw))
    assert overlap(render_figure(GAINS, CASES, tiny))


def test_what_the_layout_leaves_out_lies_inside_its_axes():
    # insets and legends are left out of the constrained layout (plots._inside) because they
    # lie inside their axes, where they cannot change the layout
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    checked = 0
    for spec, cases, data in [(FIG11, CASES, _data), (FIG13, CASES, _data), _step_figure()]:
        fig = render_figure(spec, cases, data)
        FigureCanvasAgg(fig).draw()
        r = fig.canvas.get_renderer()
        for ax in fig.axes:
            for a in [*ax.child_axes, *([ax.get_legend()] if ax.get_legend() else [])]:
                assert not a.get_in_layout()
                box, frame = a.get_window_extent(r), ax.get_window_extent(r)
                assert frame.x0 <= box.x0 and box.x1 <= frame.x1
                assert frame.y0 <= box.y0 and box.y1 <= frame.y1
                checked += 1
    assert checked >= 5            # FIG11's two legends, FIG13's two, the inset and its legend


def test_a_pyplot_figure_keeps_matplotlibs_own_title_placement():
    # in a window a zoom can make an offset text appear: there the titles follow it
    import matplotlib.pyplot as plt
    fig = render_figure(FIG13, CASES, _data, pyplot=True)
    try:
        assert fig.axes[0]._autotitlepos is not False
    finally:
        plt.close(fig)
    fig = render_figure(FIG13, CASES, _data)
    assert fig.axes[0]._autotitlepos is False               # drawn once into a file: placed
