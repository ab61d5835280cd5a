"""A gain-scheduled controller: numerator and denominator coefficients polynomial in theta.

With the normalized scheduling value x = (theta - center) / scale,
num(s; x) = sum_k x^k num_k(s) and den(s; x) = sum_k x^k den_k(s) (each list highest power first,
in s, or in z for a discrete controller, the fixed integrator factor included in every den_k).
Frozen at a theta it is an ordinary :class:`~fjrtune.solver.controller.Controller`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controller import Controller

# The scheduling degrees fjrtune designs: 1 affine, 2 quadratic.
SCHEDULE_DEGREES = (1, 2)


@dataclass(frozen=True)
class ScheduledController:
    """C(s; theta) = num(s; x) / den(s; x), x = (theta - center) / scale.

    Parameters
    ----------
    num, den : tuple of ndarray
        ``num[k]``, ``den[k]``: the coefficients of x^k (highest power of s or z first); all
        ``num[k]`` of one length, all ``den[k]`` of one length.
    center, scale : float
        The normalization of theta.
    theta_range : tuple of float
        The theta interval over which the design was verified (frozen loops on the data and on
        FRFs interpolated between the configurations).
    ts_s : float or None
        Sample time of a discrete controller.
    """

    num: tuple[np.ndarray, ...]
    den: tuple[np.ndarray, ...]
    center: float
    scale: float
    theta_range: tuple[float, float]
    ts_s: float | None = None

    def __post_init__(self) -> None:
        num = tuple(np.asarray(n, dtype=float) for n in self.num)
        den = tuple(np.asarray(d, dtype=float) for d in self.den)
        if len(num) != len(den) or not num:
            raise ValueError(f"a scheduled controller needs as many numerator as denominator terms, got {len(num)} and {len(den)}")
        if len({n.size for n in num}) != 1 or len({d.size for d in den}) != 1:
            raise ValueError("the terms of a scheduled controller's numerator (and of its denominator) must have one length")
        if not all(np.all(np.isfinite(a)) for a in num + den):
            raise ValueError("scheduled controller coefficients must be finite numbers")
        if not (np.isfinite(self.scale) and self.scale > 0 and np.isfinite(self.center)):
            raise ValueError(f"scheduling normalization center={self.center}, scale={self.scale}: scale must be positive")
        lo, hi = (float(v) for v in self.theta_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
            raise ValueError(f"theta_range {self.theta_range} must be an interval [lo, hi]")
        object.__setattr__(self, "num", num)
        object.__setattr__(self, "den", den)
        object.__setattr__(self, "theta_range", (lo, hi))

    @property
    def degree(self) -> int:
        """The polynomial degree in x."""
        return len(self.num) - 1

    def normalized(self, theta: float | np.ndarray) -> float | np.ndarray:
        """x = (theta - center) / scale."""
        return (np.asarray(theta, dtype=float) - self.center) / self.scale

    def polynomials(self, theta: float) -> tuple[np.ndarray, np.ndarray]:
        """(num, den) at ``theta``, not normalized."""
        x = float(self.normalized(theta))
        powers = x ** np.arange(self.degree + 1)
        return sum(p * n for p, n in zip(powers, self.num)), sum(p * d for p, d in zip(powers, self.den))

    def at(self, theta: float) -> Controller:
        """The frozen controller at ``theta`` (its denominator's leading coefficient 1)."""
        num, den = self.polynomials(theta)
        return Controller(num, den, self.ts_s)

    def verified(self, theta: float) -> bool:
        """Whether ``theta`` lies in the verified range."""
        return self.theta_range[0] <= theta <= self.theta_range[1]
