"""Input profiles shared by the plant tests and benchmarks."""
from __future__ import annotations

import math

WMAX = 100 * math.pi


def omega_profile(t: float) -> float:
    """Pump-speed test profile: steps, ramps and full-speed reversals, within the stroke."""
    if t < 0.2:
        return 0.0
    if t < 0.4:
        return WMAX                       # full speed extension
    if t < 0.6:
        return -WMAX                      # full-speed reversal
    if t < 1.2:
        return -WMAX * 0.5 + WMAX * (t - 0.6) / 0.6   # ramp through zero
    if t < 1.5:
        return 0.3 * WMAX
    if t < 1.8:
        return -0.3 * WMAX
    if t < 2.5:
        return 0.2 * WMAX * math.sin(2 * math.pi * 2.0 * (t - 1.8))
    if t < 2.7:
        return -WMAX
    if t < 2.9:
        return WMAX
    if t < 3.5:
        return 2.0                        # creeping (Stribeck region)
    if t < 4.0:
        return -2.0
    return 50.0 * math.sin(2 * math.pi * 5.0 * (t - 4.0))


def load_profile(t: float) -> float:
    """Load-force test profile: steps and a ramp, well inside the relief setting."""
    if t < 1.0:
        return 0.0
    if t < 2.0:
        return 2000.0
    if t < 3.0:
        return 2000.0 - 4000.0 * (t - 2.0)
    if t < 4.0:
        return -1000.0
    return 500.0
