"""Design specifications: margin circle, the weights W_S, W_T, W_U (docs/method.md eqs. 8-17) and
the dynamic stiffness |G S| <= 1/K (the gang of four's fourth block)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np

# Upper bounds that keep every weight finite on any data a design accepts (frequencies up to
# fjrtune.solver.limits.MAX_FREQ_HZ: |W_T| <= (1e3 * 2 pi 1e9)^10 / 0.01 ~ 1e130); values past
# them mean nothing a drive could meet. 1e308 used to overflow into cvxpy's "Parameter value must be real".
MAX_GM = 1000.0  # 60 dB
MIN_MT = 0.01
MAX_ALPHA = 1e12  # |U| <= 1e-12 (Nm/rad for a torque-to-angle plant)
MAX_N = 10
MAX_TAU_S = 1000.0
MAX_STIFFNESS = 1e12  # |G S| <= 1e-12 (rad/Nm for a torque-to-angle plant)


@dataclass(frozen=True)
class Spec:
    """Loop-shaping specification shared by every configuration.

    Parameters
    ----------
    gm : float
        Gain margin g_m (linear, > 1).
    pm_deg : float
        Phase margin phi_m in degrees, in (0, 90).
    mt : float
        Bound M_t on |T| (> 0).
    alpha : float
        Weight of U: |alpha U| <= 1 (>= 0; 0 disables the bound).
    n : int
        Roll-off order of W_T (>= 0).
    tau_s : float
        Time constant of W_T in s (>= 0): W_T = (tau s + 1)^n / M_t.
    stiffness : float
        Dynamic stiffness K (>= 0; 0 disables the bound), in the data's input per output unit
        (Nm/rad for a torque-to-angle FRF): |G S| <= 1/K at every frequency, so that a torque
        disturbance of 1 Nm moves the output by at most 1/K rad. With an integrating plant
        G S -> 1/C(0), so it also asks C(0) >= K.

    Notes
    -----
    The margin circle has centre -sigma and radius r_m with
    ``sigma = (gm^2 - 1) / (2 gm (gm cos pm - 1))`` and
    ``r_m = ((gm - 1)^2 + 2 gm (1 - cos pm)) / (2 gm (gm cos pm - 1))``.
    """

    # Each field's command-line flag and help ("off": what its default 0 means; "sep": before the
    # default in the help); the CLI builds its flags from these.
    gm: float = field(default=2.0, metadata={"flag": "gm", "help": "gain margin g_m (> 1)"})
    pm_deg: float = field(default=30.0, metadata={"flag": "pm", "help": "phase margin phi_m in degrees, in (0, 90)"})
    mt: float = field(default=1.3, metadata={"flag": "mt", "help": "bound M_t on |T|"})
    alpha: float = field(default=0.0, metadata={"flag": "alpha", "help": "bound |alpha U| <= 1 on the control effort", "off": "off"})
    n: int = field(default=2, metadata={"flag": "n", "help": "roll-off order of W_T"})
    tau_s: float = field(default=0.0, metadata={"flag": "tau", "help": "roll-off time constant of W_T in s", "off": "no roll-off"})
    stiffness: float = field(default=0.0, metadata={
        "flag": "stiffness", "metavar": "K", "off": "off", "sep": "; ",
        "help": "dynamic stiffness bound |G S| <= 1/K in the data's input per output (Nm/rad for torque to angle): "
                "1 Nm of torque disturbance moves the link by at most 1/K rad at any frequency"})

    def __post_init__(self) -> None:
        def need(ok: bool, message: str) -> None:
            if not ok:
                raise ValueError(message)

        for name in ("gm", "pm_deg", "mt", "alpha", "tau_s", "n", "stiffness"):
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            try:
                ok = ok and math.isfinite(value)
            except OverflowError:  # an int too large for a float
                ok = False
            need(ok, f"{name}={_short(value)} must be a finite number")
        need(self.gm > 1.0, f"gain margin g_m={self.gm} must be > 1")
        need(self.gm <= MAX_GM, f"gain margin g_m={self.gm:g} is too large: use g_m <= {MAX_GM:g} (60 dB; typical 2 to 3)")
        need(0.0 < self.pm_deg < 90.0, f"phase margin phi_m={self.pm_deg} deg must be in (0, 90) deg")
        need(self.mt > 0.0, f"M_t={self.mt} must be > 0 (it bounds |T|; typical 1.1 to 2)")
        need(self.mt >= MIN_MT, f"M_t={self.mt:g} must be >= {MIN_MT:g} (it bounds |T|, which tends to 1 at low frequencies; typical 1.1 to 2)")
        need(self.alpha >= 0.0, f"alpha={self.alpha} must be >= 0 (0 disables the bound on U)")
        need(
            self.alpha <= MAX_ALPHA,
            f"alpha={self.alpha:g} is too large: use alpha <= {MAX_ALPHA:g} (|alpha U| <= 1 bounds |U| by "
            "1/alpha, e.g. alpha = 1e-4 for |U| <= 1e4 Nm/rad)",
        )
        need(float(self.n) == int(self.n) and self.n >= 0, f"roll-off order n={self.n} must be an integer >= 0")
        need(self.n <= MAX_N, f"roll-off order n={self.n:g} is too large: use n <= {MAX_N} (typical 1 or 2)")
        need(self.tau_s >= 0.0, f"tau={self.tau_s} s must be >= 0")
        need(
            self.tau_s <= MAX_TAU_S,
            f"tau={self.tau_s:g} s is too large: use tau <= {MAX_TAU_S:g} s (W_T rolls off above 1/tau rad/s, "
            "which must lie in the measured band)",
        )
        need(self.stiffness >= 0.0, f"stiffness K={self.stiffness} must be >= 0 (0 disables the bound on G S)")
        need(
            self.stiffness <= MAX_STIFFNESS,
            f"stiffness K={self.stiffness:g} is too large: use K <= {MAX_STIFFNESS:g} (|G S| <= 1/K, e.g. K = 500 Nm/rad "
            "for at most 2 mrad per Nm of torque disturbance)",
        )
        object.__setattr__(self, "n", int(self.n))
        denom = self.gm * math.cos(math.radians(self.pm_deg)) - 1.0
        need(
            denom > 1e-9,
            f"g_m={self.gm} and phi_m={self.pm_deg} deg give no valid margin circle: need g_m cos(phi_m) > 1 "
            f"(for g_m={self.gm}, phi_m < {math.degrees(math.acos(1.0 / self.gm)):.2f} deg)",
        )
        sigma, r_m = self.sigma, self.r_m
        need(0.0 < r_m < sigma, f"margin circle (sigma={sigma:.4g}, r_m={r_m:.4g}) contains 0; lower g_m or phi_m")
        need(
            abs(sigma - 1.0) < r_m,
            f"margin circle (sigma={sigma:.4g}, r_m={r_m:.4g}) does not contain -1: g_m={self.gm:g} and "
            f"phi_m={self.pm_deg:g} deg are at the edge of their ranges; raise them (typical g_m 2, phi_m 30 deg)",
        )

    @property
    def pm_rad(self) -> float:
        """Phase margin in rad."""
        return math.radians(self.pm_deg)

    @property
    def sigma(self) -> float:
        """Margin-circle centre is at -sigma (eq. 9)."""
        c = math.cos(self.pm_rad)
        return (self.gm**2 - 1.0) / (2.0 * self.gm * (self.gm * c - 1.0))

    @property
    def r_m(self) -> float:
        """Margin-circle radius (eq. 10)."""
        c = math.cos(self.pm_rad)
        return ((self.gm - 1.0) ** 2 + 2.0 * self.gm * (1.0 - c)) / (2.0 * self.gm * (self.gm * c - 1.0))

    def w_s(self, zeta_rad_s: float, omega_rad_s: np.ndarray) -> np.ndarray:
        """W_S = zeta / (j w)."""
        return zeta_rad_s / (1j * np.asarray(omega_rad_s))

    def w_t(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """W_T = (tau j w + 1)^n / M_t."""
        return (1j * self.tau_s * np.asarray(omega_rad_s) + 1.0) ** self.n / self.mt

    def w_u(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """W_U = alpha (constant)."""
        return np.full(np.shape(omega_rad_s), self.alpha, dtype=complex)

    def to_dict(self) -> dict:
        """The spec as the gains file stores it."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, block: Mapping[str, Any]) -> "Spec":
        """The spec a gains file's ``spec`` block stores (the inverse of :meth:`to_dict`).

        Keys beyond the spec's own (the design options a gains file stores beside them) are left
        to the caller. A block without ``stiffness`` (written before that bound) has none.

        Raises
        ------
        ValueError
            Naming the missing keys, or the key whose value is refused, its value and why.
        """
        if not isinstance(block, Mapping):
            raise ValueError(f"the spec block must be a JSON object, got {_short(block)}")
        missing = [f.name for f in fields(cls) if f.name not in block and f.name != "stiffness"]
        if missing:
            raise ValueError(f"the spec block has no {', '.join(missing)}")
        values = {f.name: block.get(f.name, 0.0) for f in fields(cls)}
        try:
            return cls(**values)
        except (TypeError, ValueError) as exc:
            problem = str(exc)
        # name the key: the first whose value alone (the others at their defaults) is refused
        for key, value in values.items():
            try:
                cls(**{key: value})
            except (TypeError, ValueError):
                raise ValueError(f"spec.{key} is {_value_text(value)}: {problem}") from None
        raise ValueError(f"the spec block is not valid: {problem}")


def _value_text(value: object) -> str:
    """A JSON value for a message (a float as Python writes it), cut short."""
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


def _short(value: object) -> str:
    """repr of a value for a message, cut short (a 400-digit integer stays readable)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:20]}...({len(text)} characters)"
