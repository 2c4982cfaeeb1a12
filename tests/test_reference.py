"""The reference generator: shapes as specified, derivatives consistent, core protocol."""
from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest

from controllers import Reference, ReferenceParams
from controllers.reference import SHAPES, evaluate

PARAMS = {
    "step": ReferenceParams(shape="step", amplitude=0.01, offset=0.002, t_start=0.5),
    "sine": ReferenceParams(shape="sine", amplitude=0.005, frequency=0.7, offset=-0.001, t_start=0.3),
    "ramp": ReferenceParams(shape="ramp", amplitude=0.02, rise_time=1.5, t_start=0.2),
    "trapezoid": ReferenceParams(shape="trapezoid", amplitude=0.008, frequency=0.25, rise_time=0.4,
                                 offset=0.001, t_start=0.6),
    "smooth_step": ReferenceParams(shape="smooth_step", amplitude=-0.01, rise_time=0.8,
                                   offset=0.003, t_start=0.1),
    "multisine": ReferenceParams(shape="multisine", amplitude=0.006, frequency=0.4, harmonics=4),
    "chirp": ReferenceParams(shape="chirp", amplitude=0.004, frequency=0.2, f_end=2.0,
                             duration=3.0, t_start=0.25),
}
# Where a shape (or one of its derivatives) has a corner: keep the differences away.
CORNERS = {"step": [0.5], "sine": [0.3], "ramp": [0.2, 1.7], "smooth_step": [0.1, 0.9],
           "trapezoid": [0.6, 1.0, 2.6, 3.0, 4.6, 5.0],
           "multisine": [0.0], "chirp": [0.25, 3.25]}


def test_every_shape_is_covered():
    assert set(PARAMS) == set(SHAPES)


@pytest.mark.parametrize("shape", SHAPES)
def test_derivatives_match_finite_differences(shape):
    p = PARAMS[shape]
    h = 1e-5
    for t in np.linspace(0.0, 5.0, 401):
        if any(abs(t - c) < 5 * h for c in CORNERS[shape]):
            continue
        ym2, ym1, y0, yp1, yp2 = (evaluate(t + k * h, p) for k in (-2, -1, 0, 1, 2))
        for order in range(3):          # d/dt of output `order` is output `order + 1`
            fd = (-yp2[order] + 8 * yp1[order] - 8 * ym1[order] + ym2[order]) / (12 * h)
            scale = max(abs(y0[order + 1]), max(abs(v[order + 1]) for v in (ym2, yp2)), 1e-9)
            assert fd == pytest.approx(y0[order + 1], rel=1e-5, abs=1e-6 * scale + 1e-12), \
                (shape, t, order)


@pytest.mark.parametrize("shape", ["ramp", "smooth_step"])
def test_transitions_reach_the_target(shape):
    p = PARAMS[shape]
    assert evaluate(p.t_start - 1e-9, p)[0] == p.offset
    assert evaluate(p.t_start + p.rise_time, p)[0] == pytest.approx(p.offset + p.amplitude)
    assert evaluate(p.t_start + p.rise_time + 1.0, p) == (p.offset + p.amplitude, 0.0, 0.0, 0.0)
    mid = evaluate(p.t_start + p.rise_time / 2, p)
    assert mid[0] == pytest.approx(p.offset + p.amplitude / 2)
    assert mid[1] == pytest.approx(p.amplitude / p.rise_time * (1.0 if shape == "ramp" else 35 / 16))


def test_trapezoid_shape():
    p = PARAMS["trapezoid"]          # period 4 s, rise 0.4 s, from t = 0.6 s
    top, base = p.offset + p.amplitude, p.offset
    for t, y in [(0.6, base), (0.8, base + p.amplitude / 2), (1.0, top), (2.5, top),
                 (2.8, base + p.amplitude / 2), (3.0, base), (4.5, base), (4.8, base + p.amplitude / 2),
                 (5.0, top)]:
        assert evaluate(t, p)[0] == pytest.approx(y, abs=1e-15), t
    assert evaluate(2.8, p)[1] == pytest.approx(-p.amplitude / p.rise_time)
    with pytest.raises(ValueError, match="ReferenceParams.rise_time"):
        ReferenceParams(shape="trapezoid", frequency=1.0, rise_time=0.6)
    with pytest.raises(ValueError, match="ReferenceParams.frequency"):
        ReferenceParams(shape="trapezoid", frequency=0.0)


def test_smooth_step_is_smooth_at_both_ends():
    p = PARAMS["smooth_step"]
    for t in (p.t_start, p.t_start + p.rise_time):
        for eps in (1e-6, -1e-6):
            y = evaluate(t + eps, p)
            assert all(abs(d) < 1e-6 for d in y[1:3])


def test_step_as_specified():
    p = ReferenceParams(shape="step", amplitude=0.01, t_start=1.0)
    assert evaluate(0.999, p) == (0.0, 0.0, 0.0, 0.0)
    assert evaluate(1.0, p) == (0.01, 0.0, 0.0, 0.0)
    assert evaluate(7.0, p) == (0.01, 0.0, 0.0, 0.0)


def test_sine_as_specified():
    A, f, off, t0 = 0.005, 0.1, 0.001, 2.0
    p = ReferenceParams(shape="sine", amplitude=A, frequency=f, offset=off, t_start=t0)
    assert evaluate(1.5, p) == (off, 0.0, 0.0, 0.0)
    w = 2 * math.pi * f
    for t in (2.0, 2.5, 4.5, 9.99, 17.3):
        y = evaluate(t, p)
        tau = t - t0
        assert y == pytest.approx((off + A * math.sin(w * tau), A * w * math.cos(w * tau),
                                   -A * w * w * math.sin(w * tau), -A * w ** 3 * math.cos(w * tau)),
                                  rel=1e-12, abs=1e-15)
    # quarter period after the start: the crest
    assert evaluate(t0 + 2.5, p)[0] == pytest.approx(off + A, rel=1e-12)


def test_chirp_frequency_sweep():
    p = PARAMS["chirp"]
    f0, f1, T, A = p.frequency, p.f_end, p.duration, p.amplitude
    for tau in (0.0, 0.4, 1.7, 2.9):   # during the sweep: phase 2π(f0·τ + (f1 − f0)·τ²/(2T))
        phi = 2 * math.pi * (f0 * tau + (f1 - f0) * tau * tau / (2 * T))
        assert evaluate(p.t_start + tau, p)[0] == pytest.approx(p.offset + A * math.sin(phi),
                                                                abs=1e-15)
    for tau in (T + 0.1, T + 2.3):     # after it: a sine at f_end (y'' = −w²·(y − offset))
        y = evaluate(p.t_start + tau, p)
        assert -y[2] == pytest.approx((2 * math.pi * f1) ** 2 * (y[0] - p.offset), rel=1e-9)
        assert y[1] ** 2 + ((2 * math.pi * f1) * (y[0] - p.offset)) ** 2 == pytest.approx(
            (A * 2 * math.pi * f1) ** 2, rel=1e-9)


def test_reference_core_protocol():
    assert Reference.NAME == "Reference"
    assert Reference.INPUTS == ()
    assert [(s.name, s.unit, s.depends_on) for s in Reference.OUTPUTS] == [
        ("yd", "m", ()), ("yd_dot", "m/s", ()), ("yd_ddot", "m/s2", ()), ("yd_dddot", "m/s3", ())]
    assert Reference.SAMPLED is True
    p = PARAMS["sine"]
    r = Reference(p)
    assert r.outputs() == evaluate(0.0, p)
    r.reset(1.25)
    assert r.time == 1.25 and r.outputs() == evaluate(1.25, p)
    r.step(1.25, 0.5)
    assert r.time == 1.75 and r.outputs() == evaluate(1.75, p)
    snap = copy.deepcopy(r)
    r2 = pickle.loads(pickle.dumps(r))
    r.step(1.75, 0.25)
    snap.step(1.75, 0.25)
    r2.step(1.75, 0.25)
    assert r.outputs() == snap.outputs() == r2.outputs() == evaluate(2.0, p)
    with pytest.raises(ValueError, match="step size"):
        r.step(2.0, 0.0)
    with pytest.raises(ValueError, match="ReferenceParams"):
        Reference(object())
    assert Reference().outputs() == (0.01, 0.0, 0.0, 0.0)   # default: the 10 mm step at 0
