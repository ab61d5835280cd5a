"""A gain-scheduled controller: numerator and denominator coefficients polynomial in theta.

With the normalized scheduling value x = (theta - center) / scale,
num(s; x) = sum_k x^k num_k(s) and den(s; x) = sum_k x^k den_k(s) (each list highest power first,
in s, or in z for a discrete controller, the fixed integrator factor included in every den_k).
Frozen at a theta it is an ordinary :class:`~fjrtune.solver.controller.Controller`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controller import Controller, tustin_constant, tustin_substitute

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

    def discretize(self, ts_s: float, prewarp_hz: float | None = None) -> "ScheduledController":
        """Tustin of every term (optionally prewarped): the frozen discrete controller at each theta
        is then the Tustin discretization of the frozen continuous one, since the substitution,
        multiplied through by (z + 1)^q (q the denominator's degree, the same for every term), is
        linear in the coefficients."""
        if self.ts_s is not None:
            raise ValueError("scheduled controller is already discrete")
        c = tustin_constant(ts_s, prewarp_hz)
        order = self.den[0].size - 1
        return ScheduledController(tuple(tustin_substitute(n, order, c) for n in self.num), tuple(tustin_substitute(d, order, c) for d in self.den),
                                   self.center, self.scale, self.theta_range, ts_s)

    def to_dict(self) -> dict:
        """The gains file's ``scheduled`` block (docs/formats.md)."""
        out = {"variable": "theta", "center": self.center, "scale": self.scale, "degree": self.degree,
               "theta_range": list(self.theta_range), "controller_variable": "s" if self.ts_s is None else "z"}
        if self.ts_s is not None:
            out["ts"] = self.ts_s
        out["num"] = [[float(v) for v in n] for n in self.num]
        out["den"] = [[float(v) for v in d] for d in self.den]
        return out

    @classmethod
    def from_dict(cls, block: dict, where: str = "scheduled") -> "ScheduledController":
        """Parse a ``scheduled`` block (or its ``discrete`` part); ValueError names the bad key."""
        if not isinstance(block, dict):
            raise ValueError(f"{where}: expected a JSON object")
        for key in ("center", "scale", "theta_range", "num", "den"):
            if key not in block:
                raise ValueError(f"{where}: the key '{key}' is missing")
        if block.get("variable", "theta") != "theta":
            raise ValueError(f"{where}: variable is {block.get('variable')!r}, expected 'theta'")

        def terms(key: str) -> tuple[np.ndarray, ...]:
            value = block[key]
            if not isinstance(value, list) or not value or not all(isinstance(t, list) and t for t in value):
                raise ValueError(f"{where}: '{key}' must be a list of coefficient lists (one per power of x)")
            try:
                return tuple(np.array([float(v) for v in t]) for t in value)
            except (TypeError, ValueError):
                raise ValueError(f"{where}: '{key}' holds a value that is not a number") from None

        try:
            center, scale = float(block["center"]), float(block["scale"])
            lo, hi = (float(v) for v in block["theta_range"])
            ts = float(block["ts"]) if "ts" in block else None
        except (TypeError, ValueError):
            raise ValueError(f"{where}: center, scale, theta_range [lo, hi] and ts must be numbers") from None
        out = cls(terms("num"), terms("den"), center, scale, (lo, hi), ts)
        if "degree" in block and block["degree"] != out.degree:
            raise ValueError(f"{where}: degree {block['degree']!r} but {out.degree + 1} terms")
        return out
