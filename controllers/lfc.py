"""Feedback-linearising controller (LFC) on the third-order model (spec sections 2, 3).

The model (paper eqs. 10-16, friction slope and valve flows kept)::

    x''' = −γ1·a − γ2·v + γ3 + γ4·ω
    γ1 = (B_v + F_f′(v)) / m_p
    γ2 = (K_sp + A1²·Δ1 + A2²·Δ2) / m_p
    γ3 = (A1·Δ1·Q13i − A2·Δ2·Q24i) / m_p,  Q13i = Q1v − Q3v − Q_i,  Q24i = Q2v − Q4v + Q_i
    γ4 = (A1·Δ1 + A2·Δ2)·σ_p / m_p,        Δ1 = β_e/(V01 + A1·x),  Δ2 = β_e/(V02 − A2·x)

evaluated with the controller's own nominal parameters (the same component
laws as the plant, ``ehaplant.kernel``). The law (eqs. 17-26)::

    e = yd − x,  ė = yd′ − v,  ë = yd″ − a
    ν = yd‴ + k1·ë + k2·ė + k3·e
    ω = (γ1·a_m + γ2·v_m − γ3 + ν) / γ4,  clamped to ±omega_max

with the cancelling terms taken at the middle of the hold interval, h = Ts/2:
``x_m = x + v·h + a·h²/2``, ``v_m = v + a·h``, ``a_m = a + ν_{k−1}·h`` (ν of the
previous sample, 0 at the first) in Δ1, Δ2, γ1 and ``γ1·a + γ2·v``; the errors
and p1, p2 stay as measured. k1 = 90, k2 = 2700, k3 = 27000: (s + 30)³.
"""
from __future__ import annotations

from dataclasses import dataclass

from ehaplant.interface import Signal, check_positive, param
from ehaplant.kernel import compiled_kernel, default_kernel, python_kernel

from .base import INPUT_NAMES, NominalPlantParams, SampledController

__all__ = ["LFC", "LfcParams", "LFC_GAINS", "check_hurwitz"]

LFC_GAINS = (90.0, 2700.0, 27000.0)  # (s + 30)^3


def check_hurwitz(obj, k1: str, k2: str, k3: str) -> None:
    """``ValueError`` unless s³ + k1·s² + k2·s + k3 is Hurwitz (all positive, k1·k2 > k3)."""
    check_positive(obj, k1, k2, k3)
    a, b, c = getattr(obj, k1), getattr(obj, k2), getattr(obj, k3)
    if not a * b > c:
        raise ValueError(f"{type(obj).__name__}.{k3} must be below {k1}·{k2} = {a * b!r} for stable "
                         f"error dynamics (Hurwitz), got {k3}={c!r}")


def _gain_outputs(depends_on: tuple[str, ...]) -> tuple[Signal, ...]:
    return (
        Signal("k1", "1/s", "error-dynamics gain on the acceleration error, in force",
               depends_on=depends_on),
        Signal("k2", "1/s2", "error-dynamics gain on the velocity error, in force",
               depends_on=depends_on),
        Signal("k3", "1/s3", "error-dynamics gain on the position error, in force",
               depends_on=depends_on),
    )


@dataclass(frozen=True)
class LfcParams(NominalPlantParams):
    """Error-dynamics gains, Ts and the nominal plant model of the LFC.

    The gains are ``k1_nom``, ``k2_nom``, ``k3_nom``: the controller reports the gains in
    force as outputs ``k1``, ``k2``, ``k3``, and an FMU's variable names must be unique.
    """

    k1_nom: float = param(LFC_GAINS[0], "1/s", "gain on the acceleration error ë (output k1)")
    k2_nom: float = param(LFC_GAINS[1], "1/s2", "gain on the velocity error ė (output k2)")
    k3_nom: float = param(LFC_GAINS[2], "1/s3", "gain on the position error e (output k3)")

    def __post_init__(self) -> None:
        super().__post_init__()
        check_hurwitz(self, "k1_nom", "k2_nom", "k3_nom")


class LFC(SampledController):
    """Feedback linearisation of the third-order EHA model with mid-hold prediction.

    The gains used at a sample come from ``_schedule(e [m], de [m/s])``
    (constant here, fuzzy-scheduled in ``FLFC``).
    """

    NAME = "LfcController"
    DESCRIPTION = ("Feedback-linearising position controller of the EHA on the third-order model "
                   "(friction slope and valve flows compensated), error poles set by k1, k2, k3")
    Params = LfcParams
    OUTPUTS = (
        Signal("omega", "rad/s", "pump speed command, held over the sample", depends_on=INPUT_NAMES),
        *_gain_outputs(()),
    )

    def _nominal_gains(self) -> tuple[float, float, float]:
        p = self.params
        return float(p.k1_nom), float(p.k2_nom), float(p.k3_nom)

    def _configure(self) -> None:
        super()._configure()
        p = self.params
        P = p.plant_params().kernel()
        kernel = default_kernel()        # the plant's kernel (EHA_KERNEL): Python or numba
        self._kernel_name = kernel.name
        self._gammas = kernel.gammas
        self._P = kernel.pack(P)
        self._wmax = P[8]                 # omega_max
        self._h_mid = 0.5 * float(p.Ts)   # the middle of the hold interval

    def _reset_state(self) -> None:
        self._nu_prev = 0.0

    # the kernel's functions are not copied or pickled (an FMU state holds the core)
    def __getstate__(self):
        state = self.__dict__.copy()
        state.pop("_gammas", None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        if "_kernel_name" in state:
            kernel = (compiled_kernel() if state["_kernel_name"] == "numba" else None) or python_kernel
            self._gammas = kernel.gammas
            self._P = kernel.pack([float(c) for c in self._P])

    def gammas(self, x: float, v: float, p1: float, p2: float) -> tuple[float, float, float, float]:
        """(γ1, γ2, γ3, γ4) of the nominal third-order model at (x, v, p1, p2)
        (``ehaplant.kernel``'s ``gammas`` with the controller's nominal parameters)."""
        return self._gammas(x, v, p1, p2, self._P)

    def update(self, t: float, yd: float, yd_dot: float, yd_ddot: float, yd_dddot: float,
               x: float, v: float, a: float, p1: float, p2: float) -> float:
        """One sample at ``t``; returns omega [rad/s] and holds (omega, k1, k2, k3)."""
        h = self._h_mid
        wmax = self._wmax
        e = yd - x
        de = yd_dot - v
        k1, k2, k3 = self._schedule(e, de)
        nu = yd_dddot + k1 * (yd_ddot - a) + k2 * de + k3 * e
        x_m = x + v * h + 0.5 * a * h * h
        v_m = v + a * h
        a_m = a + self._nu_prev * h
        g1, g2, g3, g4 = self._gammas(x_m, v_m, p1, p2, self._P)
        omega = (g1 * a_m + g2 * v_m - g3 + nu) / g4
        omega = -wmax if omega < -wmax else wmax if omega > wmax else omega
        self._nu_prev = nu
        self._held = (omega, k1, k2, k3)
        return omega
