"""Fixed-order controllers C = N/D, in s or in z, and their parameterization for synthesis.

Coefficients are stored highest power first, s in rad/s (as scipy and python-control use them).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np

def _trim(poly: np.ndarray) -> np.ndarray:
    """Drop leading zero coefficients (keeps at least one)."""
    poly = np.atleast_1d(np.asarray(poly, dtype=float))
    nz = np.flatnonzero(poly != 0.0)
    return poly[nz[0]:] if nz.size else poly[-1:]


@dataclass(frozen=True)
class Controller:
    """A SISO transfer function C = num/den.

    Parameters
    ----------
    num, den : ndarray
        Polynomial coefficients, highest power first (s in rad/s, or z).
    ts_s : float or None
        Sample time in s for a discrete controller in z; None for continuous time.
    """

    num: np.ndarray
    den: np.ndarray
    ts_s: float | None = None

    def __post_init__(self) -> None:
        num = _trim(self.num)
        den = _trim(self.den)
        if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
            raise ValueError("controller coefficients must be finite numbers")
        if not np.any(den != 0.0):
            raise ValueError("controller denominator is zero")
        if num.size > den.size:
            raise ValueError(f"controller is improper: numerator degree {num.size - 1} > denominator degree {den.size - 1}")
        if self.ts_s is not None and not (np.isfinite(self.ts_s) and self.ts_s > 0):
            raise ValueError(f"sample time ts={self.ts_s} s must be positive")
        # Normalize so the leading denominator coefficient is 1: one representation per controller.
        scale = den[0]
        num, den = num / scale, den / scale
        num.setflags(write=False)
        den.setflags(write=False)
        object.__setattr__(self, "num", num)
        object.__setattr__(self, "den", den)
        if self.ts_s is not None:
            object.__setattr__(self, "ts_s", float(self.ts_s))

    def scaled(self, factor: float) -> "Controller":
        """The same controller with its gain multiplied by ``factor``."""
        return Controller(self.num * factor, self.den, self.ts_s)

    @property
    def variable(self) -> Literal["s", "z"]:
        """``"s"`` for continuous, ``"z"`` for discrete time."""
        return "s" if self.ts_s is None else "z"

    def evaluate(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """C(j w) (continuous) or C(exp(j w ts)) (discrete)."""
        x = _point(np.asarray(omega_rad_s, dtype=float), self.ts_s)
        return np.polyval(self.num, x) / np.polyval(self.den, x)

    def poles(self) -> np.ndarray:
        """Roots of the denominator."""
        return np.roots(self.den) if self.den.size > 1 else np.zeros(0, dtype=complex)

    @cached_property
    def _deflate_boundary(self) -> tuple[int, np.ndarray]:
        """Integrators (exact factors s, or z - 1) and the denominator left after removing them
        (made once: an analysis asks for every configuration, a descent for every step)."""
        den = self.den
        count = 0
        while den.size > 1:
            at_boundary = den[-1] if self.ts_s is None else np.sum(den)
            if abs(at_boundary) > 1e-12 * np.sum(np.abs(den)):
                break
            den = den[:-1] if self.ts_s is None else np.polydiv(den, [1.0, -1.0])[0]
            count += 1
        return count, den

    def boundary_poles(self) -> int:
        """Number of integrator poles (exact factors s, or z - 1, of the denominator)."""
        return self._deflate_boundary[0]

    def unstable_poles(self) -> int:
        """Number of poles not strictly stable, the integrators (exact factors s, z - 1) excepted.

        A pole on the stability boundary elsewhere (z = -1, s = +-j w) counts: the Nyquist contour
        would pass through it, and the loop cannot be vouched for.
        """
        return self._unstable_poles

    @cached_property
    def _unstable_poles(self) -> int:
        den = self._deflate_boundary[1]
        p = np.roots(den) if den.size > 1 else np.zeros(0, dtype=complex)
        if self.ts_s is None:
            return int(np.sum(p.real >= 0))
        return int(np.sum(np.abs(p) >= 1.0 - 1e-12))

    def to_tf(self):
        """The controller as a python-control ``TransferFunction``."""
        import control

        return control.tf(self.num, self.den) if self.ts_s is None else control.tf(self.num, self.den, self.ts_s)

    @classmethod
    def from_tf(cls, tf) -> "Controller":
        """A controller from a SISO python-control ``TransferFunction``."""
        if tf.ninputs != 1 or tf.noutputs != 1:
            raise ValueError(f"controller must be SISO, got {tf.noutputs}x{tf.ninputs}")
        num = np.asarray(tf.num[0][0], dtype=float)
        den = np.asarray(tf.den[0][0], dtype=float)
        dt = tf.dt
        ts = None if (dt is None or dt == 0) else float(dt)
        if dt is True:
            raise ValueError("discrete controller without a sample time; give dt in seconds")
        return cls(num, den, ts)

    def discretize(self, ts_s: float, method: Literal["tustin"] = "tustin", prewarp_hz: float | None = None) -> "Controller":
        """Tustin (bilinear) discretization, optionally prewarped at ``prewarp_hz``.

        Parameters
        ----------
        ts_s : float
            Sample time in s.
        method : {"tustin"}
        prewarp_hz : float, optional
            Frequency at which the discrete response matches the continuous one exactly.

        Returns
        -------
        Controller
            Discrete controller in z with sample time ``ts_s``.
        """
        if self.ts_s is not None:
            raise ValueError("controller is already discrete")
        if method != "tustin":
            raise ValueError(f"unknown discretization method {method!r}; use 'tustin'")
        c = tustin_constant(ts_s, prewarp_hz)
        order = self.den.size - 1
        return Controller(tustin_substitute(self.num, order, c), tustin_substitute(self.den, order, c), ts_s)


def tustin_constant(ts_s: float, prewarp_hz: float | None = None) -> float:
    """c of Tustin's s = c (z - 1) / (z + 1): 2 / ts, or prewarped to match at ``prewarp_hz``."""
    if not ts_s > 0:
        raise ValueError(f"sample time ts={ts_s} s must be positive")
    if prewarp_hz is None:
        return 2.0 / ts_s
    w = 2 * np.pi * prewarp_hz
    if not 0 < w * ts_s < np.pi:
        raise ValueError(f"prewarp frequency {prewarp_hz} Hz must lie in (0, {0.5 / ts_s} Hz)")
    return float(w / np.tan(w * ts_s / 2.0))


def tustin_substitute(poly: np.ndarray, order: int, c: float) -> np.ndarray:
    """The polynomial in z of ``poly`` (in s, highest power first, degree <= ``order``) with
    s = c (z - 1) / (z + 1), multiplied through by (z + 1)^order: linear in ``poly``."""
    out = np.zeros(order + 1)
    for k, a in enumerate(np.asarray(poly, dtype=float)[::-1]):  # a multiplies s^k
        term = a * c**k * np.polymul(np.poly(np.ones(k)), np.poly(-np.ones(order - k)))
        out = np.polyadd(out, term)
    return out


def _point(omega_rad_s: np.ndarray, ts_s: float | None) -> np.ndarray:
    """The complex point s = j w, or z = exp(j w ts)."""
    return 1j * omega_rad_s if ts_s is None else np.exp(1j * omega_rad_s * ts_s)


@dataclass(frozen=True)
class Structure:
    """The fixed-order controller structure that synthesis tunes.

    N = sum_k h_k b^k,  D = f * sum_k t_k b^k, with the basis b = s/omega_scale (continuous) or
    b = z (discrete) and the fixed factor f = 1, or the integrator f = s/omega_scale (z - 1).

    Parameters
    ----------
    qn, qd : int
        Numerator and denominator orders (without the fixed factor).
    integrator : bool
        Fix an integrator 1/s (1/(z-1) in discrete time) in the controller.
    ts_s : float or None
        Sample time for a discrete controller; None for continuous.
    min_zero_rad_s : float or None
        The lowest frequency the controller's zeros may have; None: the synthesis' default
        (:attr:`fjrtune.solver._loop_data.LoopData.zero_floor_rad_s`, a decade below the data for a
        loop with an integrator). A closed-loop pole sits next to the lowest zero, so a task that
        needs every mode to decay fast gives its floor here.
    """

    qn: int = 2
    qd: int = 2
    integrator: bool = False
    ts_s: float | None = None
    min_zero_rad_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("qn", "qd"):
            value = getattr(self, name)
            if int(value) != value or value < 0:
                raise ValueError(f"controller order {name}={value} must be an integer >= 0")
        if self.qn > self.qd + int(self.integrator):
            raise ValueError(
                f"controller with numerator order {self.qn} and denominator order {self.qd + int(self.integrator)} "
                "is improper; use qn <= qd (+1 with the integrator)"
            )
        if self.ts_s is not None and not self.ts_s > 0:
            raise ValueError(f"sample time ts={self.ts_s} s must be positive")
        if self.min_zero_rad_s is not None and not (np.isfinite(self.min_zero_rad_s) and self.min_zero_rad_s > 0):
            raise ValueError(f"lowest zero frequency {self.min_zero_rad_s} rad/s must be a positive number")

    @property
    def n_params(self) -> int:
        """Number of tuned coefficients (numerator then denominator)."""
        return self.qn + 1 + self.qd + 1

    def bases(self, omega_rad_s: np.ndarray, omega_scale: float) -> tuple[np.ndarray, np.ndarray]:
        """Complex basis matrices.

        Returns
        -------
        bn : ndarray (K, qn + 1)
            N(j w_k) = bn[k] @ h.
        bd : ndarray (K, qd + 1)
            D(j w_k) = bd[k] @ t, the fixed factor included.
        """
        omega = np.asarray(omega_rad_s, dtype=float)
        if self.ts_s is None:
            b = 1j * omega / omega_scale
            fixed = b if self.integrator else np.ones_like(b)
        else:
            b = np.exp(1j * omega * self.ts_s)
            fixed = (b - 1.0) if self.integrator else np.ones_like(b)
        powers_n = b[:, None] ** np.arange(self.qn + 1)[None, :]
        powers_d = b[:, None] ** np.arange(self.qd + 1)[None, :]
        return powers_n, fixed[:, None] * powers_d

    def controller(self, h: np.ndarray, t: np.ndarray, omega_scale: float, gain_scale: float) -> Controller:
        """The controller with scaled coefficients h (numerator), t (denominator).

        ``gain_scale`` multiplies N (it brings the data's |G| to order one).
        """
        h = np.asarray(h, dtype=float)
        t = np.asarray(t, dtype=float)
        if self.ts_s is None:
            num = gain_scale * h / omega_scale ** np.arange(self.qn + 1)
            den = t / omega_scale ** np.arange(self.qd + 1)
            num, den = num[::-1], den[::-1]
            if self.integrator:
                den = np.append(den, 0.0) / omega_scale
        else:
            num = gain_scale * h[::-1]
            den = t[::-1]
            if self.integrator:
                den = np.polymul(den, [1.0, -1.0])
        return Controller(num, den, self.ts_s)

    def full_degree(self, controller: Controller, pole_rad_s: float) -> Controller:
        """``controller`` written with a free denominator of full degree ``qd``.

        The synthesis keeps the number of stable roots of the free denominator (docs/method.md),
        so a start needs all ``qd`` of them: N and D are multiplied by z^k (discrete) or
        (s / pole_rad_s + 1)^k (continuous), which leaves C unchanged; when the numerator has no
        room for that, only D is multiplied, adding poles at z = 0 or s = -pole_rad_s (choose it
        well above the data). Controllers that do not fit the structure are returned as they are.
        """
        den = controller.den
        fixed = 0
        if self.integrator:
            root = np.array([1.0, 0.0]) if self.ts_s is None else np.array([1.0, -1.0])
            q, rem = np.polydiv(den, root)
            if np.max(np.abs(rem)) > 1e-9 * np.max(np.abs(den)):
                return controller
            fixed = 1
        k = self.qd - (den.size - 1 - fixed)
        if k <= 0:
            return controller
        factor = np.array([1.0, 0.0]) if self.ts_s is not None else np.array([1.0 / pole_rad_s, 1.0])
        pad = np.array([1.0])
        for _ in range(k):
            pad = np.polymul(pad, factor)
        num = controller.num
        if num.size - 1 + k <= self.qn:
            num = np.polymul(num, pad)
        return Controller(num, np.polymul(den, pad), controller.ts_s)

    def poles_within(self, controller: Controller, limit_rad_s: float) -> Controller:
        """A continuous ``controller`` with its poles beyond ``limit_rad_s`` moved in to that
        magnitude (their angles, so their damping, kept) and its numerator scaled so that the
        gain below every pole is unchanged; the controller itself when no pole is beyond it (or
        for a discrete one)."""
        if self.ts_s is not None or controller.ts_s is not None:
            return controller
        poles = np.roots(controller.den)
        mag = np.abs(poles)
        far = mag > limit_rad_s
        if not far.any():
            return controller
        moved = np.where(far, poles * (limit_rad_s / np.maximum(mag, 1e-300)), poles)
        # (s - p) is -p below the pole: the gain there keeps its value if N takes prod(p' / p)
        scale = float(np.real(np.prod(moved[far] / poles[far])))
        den = np.real(np.poly(moved)) * controller.den[0]
        return Controller(controller.num * scale, den, None)

    def coefficients(self, controller: Controller, omega_scale: float, gain_scale: float) -> tuple[np.ndarray, np.ndarray]:
        """Scaled (h, t) of a controller of this structure (inverse of :meth:`controller`)."""
        if (controller.ts_s is None) != (self.ts_s is None):
            raise ValueError("initial controller must be continuous for a continuous design, discrete for a discrete one")
        num, den = controller.num, controller.den
        if self.integrator:
            root = np.array([1.0, 0.0]) if self.ts_s is None else np.array([1.0, -1.0])
            den, rem = np.polydiv(den, root)
            if np.max(np.abs(rem)) > 1e-9 * np.max(np.abs(controller.den)):
                raise ValueError("initial controller has no integrator but the structure fixes one")
        if num.size > self.qn + 1 or den.size > self.qd + 1:
            raise ValueError(
                f"initial controller (degrees {num.size - 1}/{den.size - 1 + int(self.integrator)}) does not fit "
                f"the structure qn={self.qn}, qd={self.qd}{' + integrator' if self.integrator else ''}"
            )
        h = np.zeros(self.qn + 1)
        t = np.zeros(self.qd + 1)
        h[: num.size] = num[::-1]
        t[: den.size] = den[::-1]
        if self.ts_s is None:
            h = h * omega_scale ** np.arange(self.qn + 1) / gain_scale
            t = t * omega_scale ** np.arange(self.qd + 1)
            if self.integrator:
                t = t * omega_scale
        else:
            h = h / gain_scale
        return h, t
