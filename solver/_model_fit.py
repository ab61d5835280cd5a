"""Parametric joint model (docs/method.md eq. 1) fitted to one configuration's FRF.

G(s) = exp(-s Td) / (J s^2 + B s) * prod_k (w_nk^2 / w_ak^2) (s^2 + 2 eta_ak w_ak s + w_ak^2)
                                             / (s^2 + 2 eta_nk w_nk s + w_nk^2)

Each flexible-mode factor is 1 at DC, so J alone sets the low-frequency gain |G| ~ 1/(J w^2).
Units: J in kg m^2, B in N m s/rad, frequencies in rad/s (``*_rad_s``), delay in s; the FRF is
motor torque -> link angle in rad/Nm. Used by the model-based baseline and for intuition; the
fjrtune method itself needs no model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, nnls
from scipy.signal import find_peaks

from .frf import FRFConfig

MAX_MODES = 3
# A resonance counts as "clear" when |G w^2| rises this much (3 dB, natural log) above both sides.
_PEAK_PROMINENCE = np.log(10 ** (3.0 / 20.0))
_ETA_BOUNDS = (1e-4, 0.99)
# Anti-resonances may sit above the band (a mode with no visible anti-resonance is the limit w_a -> inf).
_ANTI_RESONANCE_REACH = 10.0


@dataclass(frozen=True)
class JointModel:
    """A flexible-joint model of docs/method.md eq. 1.

    Parameters
    ----------
    J_kgm2 : float
        Rigid-body inertia (> 0).
    B_nms_per_rad : float
        Viscous damping (>= 0).
    modes : tuple of (w_a_rad_s, eta_a, w_n_rad_s, eta_n)
        Flexible modes: anti-resonance and resonance frequency (rad/s) and damping ratio.
    delay_s : float
        Pure delay Td (>= 0).
    fit_error : float or None
        Relative RMS error of the fit, sqrt(mean |G_fit/G_meas - 1|^2); None if not fitted.
    """

    J_kgm2: float
    B_nms_per_rad: float
    modes: tuple[tuple[float, float, float, float], ...] = ()
    delay_s: float = 0.0
    fit_error: float | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.J_kgm2) and self.J_kgm2 > 0):
            raise ValueError(f"inertia J={self.J_kgm2} kg m^2 must be positive")
        if not (np.isfinite(self.B_nms_per_rad) and self.B_nms_per_rad >= 0):
            raise ValueError(f"damping B={self.B_nms_per_rad} N m s/rad must be >= 0")
        if not (np.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ValueError(f"delay Td={self.delay_s} s must be >= 0")
        modes = tuple(tuple(float(v) for v in m) for m in self.modes)
        for k, m in enumerate(modes):
            if len(m) != 4:
                raise ValueError(f"mode {k}: give (w_a_rad_s, eta_a, w_n_rad_s, eta_n), got {m}")
            w_a, eta_a, w_n, eta_n = m
            if not (w_a > 0 and w_n > 0 and np.isfinite(w_a) and np.isfinite(w_n)):
                raise ValueError(f"mode {k}: frequencies w_a={w_a}, w_n={w_n} rad/s must be positive")
            if not (0 < eta_a < 1 and 0 < eta_n < 1):
                raise ValueError(f"mode {k}: damping ratios eta_a={eta_a}, eta_n={eta_n} must be in (0, 1)")
        object.__setattr__(self, "modes", modes)

    def evaluate(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """G(j w) at the angular frequencies ``omega_rad_s`` (any shape)."""
        omega = np.asarray(omega_rad_s, dtype=float)
        return _evaluate(omega, self.J_kgm2, self.B_nms_per_rad, np.array(self.modes).reshape(-1, 4), self.delay_s)

    def describe(self) -> str:
        """One line naming every parameter (Hz for the modes)."""
        parts = [f"J={self.J_kgm2:.4g} kg m^2", f"B={self.B_nms_per_rad:.3g} N m s/rad"]
        for w_a, eta_a, w_n, eta_n in self.modes:
            parts.append(
                f"mode anti-res {w_a / (2 * np.pi):.3g} Hz (eta {eta_a:.2g}) / res {w_n / (2 * np.pi):.3g} Hz (eta {eta_n:.2g})"
            )
        parts.append(f"delay {self.delay_s * 1e3:.3g} ms")
        if self.fit_error is not None:
            parts.append(f"fit error {100 * self.fit_error:.2g} %")
        return ", ".join(parts)


def _evaluate(omega: np.ndarray, J: float, B: float, modes: np.ndarray, delay: float) -> np.ndarray:
    s = 1j * omega
    g = np.exp(-s * delay) / (J * s**2 + B * s)
    if modes.size:
        w_a, eta_a, w_n, eta_n = (modes[:, i] for i in range(4))
        sx = s[..., None]
        factor = (w_n**2 / w_a**2) * (sx**2 + 2 * eta_a * w_a * sx + w_a**2) / (sx**2 + 2 * eta_n * w_n * sx + w_n**2)
        g = g * np.prod(factor, axis=-1)
    return g


def _smooth(y: np.ndarray) -> np.ndarray:
    """Three-point moving average (ends kept): enough to stop noise from making fake extrema."""
    if y.size < 5:
        return y
    out = y.copy()
    out[1:-1] = (y[:-2] + y[1:-1] + y[2:]) / 3.0
    return out


def _half_power_eta(logm: np.ndarray, omega: np.ndarray, k: int, sign: float) -> float:
    """Damping ratio from the -3 dB width around the peak (sign=+1) or notch (sign=-1) at index k."""
    level = sign * (logm[k] * sign - 0.5 * np.log(2.0))
    beyond = (logm * sign) < level * sign
    left = np.flatnonzero(beyond[:k])
    right = np.flatnonzero(beyond[k + 1:])
    lo = omega[left[-1]] if left.size else None
    hi = omega[k + 1 + right[0]] if right.size else None
    if lo is not None and hi is not None:
        width = hi - lo
    elif lo is not None:
        width = 2 * (omega[k] - lo)
    elif hi is not None:
        width = 2 * (hi - omega[k])
    else:
        return 0.1
    return float(np.clip(width / (2 * omega[k]), 0.005, 0.5))


def detect_modes(config: FRFConfig, max_modes: int = MAX_MODES) -> list[tuple[float, float, float, float]]:
    """Initial estimates of the clear flexible modes of one configuration.

    Resonances are the local maxima of |G (J s^2 + B s)| (J, B from the lowest tenth of the
    band; this is |G w^2| J when B is small) that stand at least 3 dB above both sides (at most
    ``max_modes``, the most prominent); each anti-resonance is the lowest point between
    the previous resonance and this one. Damping ratios come from half-power widths.

    Returns
    -------
    list of (w_a_rad_s, eta_a, w_n_rad_s, eta_n), sorted by resonance frequency.
    """
    omega = config.omega_rad_s
    # |G (J s^2 + B s)| with J, B from the lowest tenth of the band: 1 at low frequency, flexible
    # modes as dips and peaks (plain |G w^2| would show the viscous roll-off as a fake peak).
    low = np.arange(omega.size) < max(4, omega.size // 10)
    J, B = _rigid_body_guess(omega[low], config.response[low])
    logm = _smooth(np.log(np.abs(config.response)) + np.log(np.abs(J * omega**2 - 1j * B * omega)))
    peaks, props = find_peaks(logm, prominence=_PEAK_PROMINENCE)
    if peaks.size > max_modes:
        peaks = np.sort(peaks[np.argsort(props["prominences"])[::-1][:max_modes]])
    modes = []
    start = 0
    for k in peaks:
        seg = logm[start:k]
        j = start + int(np.argmin(seg)) if seg.size else k
        eta_n = _half_power_eta(logm, omega, int(k), +1.0)
        if start < j < k:
            w_a, eta_a = omega[j], _half_power_eta(logm, omega, j, -1.0)
        else:  # no dip below this resonance: a mode without visible anti-resonance
            w_a, eta_a = 3.0 * omega[-1], 0.1
        modes.append((float(w_a), float(eta_a), float(omega[k]), float(eta_n)))
        start = int(k)
    return modes


def _rigid_body_guess(omega: np.ndarray, g: np.ndarray) -> tuple[float, float]:
    """J, B from |1/G|^2 = J^2 w^4 + B^2 w^2 on a low band, relative least squares (delay-free)."""
    inv2 = np.abs(1.0 / g) ** 2
    a = np.column_stack([omega**4 / inv2, omega**2 / inv2])
    col = np.max(a, axis=0)
    col[col == 0] = 1.0
    x, _ = nnls(a / col, np.ones(omega.size))
    j2, b2 = x / col
    J = np.sqrt(j2) if j2 > 0 else float(np.median(1.0 / (np.abs(g) * omega**2)))
    return float(J), float(np.sqrt(max(b2, 0.0)))


def rigid_body_estimate(config: FRFConfig, modes: list | None = None) -> tuple[float, float]:
    """Rigid-body inertia J (kg m^2) and damping B (N m s/rad) from the low band of the data.

    The band is the part below 0.3 times the lowest anti-resonance or resonance (``modes``,
    default :func:`detect_modes`), at least the lowest tenth of the points; there
    |1/G|^2 = J^2 w^4 + B^2 w^2, solved by relative non-negative least squares (the delay drops out).
    """
    omega = config.omega_rad_s
    modes = detect_modes(config) if modes is None else modes
    first_feature = min((min(m[0], m[2]) for m in modes), default=omega[-1])
    low = omega < 0.3 * first_feature
    if np.count_nonzero(low) < 4:
        low = np.arange(omega.size) < max(4, omega.size // 10)
    return _rigid_body_guess(omega[low], config.response[low])


def fit_joint_model(config: FRFConfig, n_modes: int | None = None) -> JointModel:
    """Fit docs/method.md eq. 1 to one configuration's FRF.

    Parameters
    ----------
    config : FRFConfig
        The measured FRF (torque -> link angle).
    n_modes : int, optional
        Number of flexible modes (0 to 3); default: the number of clear resonances in the data.

    Returns
    -------
    JointModel
        With ``fit_error`` the relative RMS error on the data.

    Notes
    -----
    Initial guess: J and B from the band below the first anti-resonance/resonance, modes from the
    extrema of |G w^2|, the delay from the phase slope over the top third of the band. Then
    ``scipy.optimize.least_squares`` on the log-complex error (log|G_fit/G_meas| and the wrapped
    phase difference), with J > 0, B >= 0, 0 < eta < 1 and the resonances inside the data band,
    from three damping scalings of the guess; the best fit is returned.
    """
    if n_modes is not None and not (int(n_modes) == n_modes and 0 <= n_modes <= MAX_MODES):
        raise ValueError(f"number of flexible modes n_modes={n_modes} must be an integer in 0..{MAX_MODES}")
    omega = config.omega_rad_s
    g = config.response
    w_lo, w_hi = float(omega[0]), float(omega[-1])
    nparam_max = 3 + 4 * (MAX_MODES if n_modes is None else int(n_modes))
    if omega.size < 2 * nparam_max:
        raise ValueError(
            f"configuration '{config.name}': {omega.size} frequency points are too few to fit the joint model "
            f"(need at least {2 * nparam_max})"
        )

    guess = detect_modes(config)
    if n_modes is not None:
        guess = guess[: int(n_modes)] if len(guess) >= n_modes else guess + _filler_modes(guess, int(n_modes) - len(guess), w_lo, w_hi)
    n = len(guess)
    modes0 = np.array(guess, dtype=float).reshape(-1, 4)

    J0, B0 = rigid_body_estimate(config, guess)

    delay0 = _delay_guess(omega, g, J0, B0, modes0)

    log_wlo, log_whi = np.log(w_lo), np.log(w_hi)
    log_wa_hi = np.log(_ANTI_RESONANCE_REACH * w_hi)
    # x = [log J, c = B/J (rad/s), per mode (log w_a, eta_a, log w_n, eta_n), d = Td * w_hi]
    lower = [-np.inf, 0.0] + [log_wlo, _ETA_BOUNDS[0], log_wlo, _ETA_BOUNDS[0]] * n + [0.0]
    upper = [np.inf, w_hi] + [log_wa_hi, _ETA_BOUNDS[1], log_whi, _ETA_BOUNDS[1]] * n + [np.inf]
    lower, upper = np.array(lower), np.array(upper)
    # strictly inside the bounds (least_squares refuses a start on a bound)
    inner_lower = lower + 1e-9 * (1 + np.abs(np.where(np.isfinite(lower), lower, 0.0)))
    inner_upper = upper - 1e-9 * (1 + np.abs(np.where(np.isfinite(upper), upper, 0.0)))

    best = None
    for scale in (1.0, 0.3, 3.0):
        m0 = modes0.copy()
        m0[:, [1, 3]] = np.clip(m0[:, [1, 3]] * scale, 2 * _ETA_BOUNDS[0], 0.9)
        x0 = np.concatenate([[np.log(J0), B0 / J0], np.column_stack([np.log(m0[:, 0]), m0[:, 1], np.log(m0[:, 2]), m0[:, 3]]).ravel(), [delay0 * w_hi]])
        x0 = np.clip(x0, inner_lower, inner_upper)
        sol = least_squares(_log_residual, x0, jac=_log_jacobian, bounds=(lower, upper), x_scale="jac", method="trf",
                            max_nfev=200 * x0.size, args=(omega, g, n, w_hi))
        if best is None or sol.cost < best.cost:
            best = sol
    J, B, modes, delay = _unpack(best.x, n, w_hi)
    order = np.argsort(modes[:, 2])
    model = JointModel(float(J), float(B), tuple(map(tuple, modes[order])), float(delay))
    err = float(np.sqrt(np.mean(np.abs(model.evaluate(omega) / g - 1.0) ** 2)))
    return JointModel(model.J_kgm2, model.B_nms_per_rad, model.modes, model.delay_s, err)


def _delay_guess(omega: np.ndarray, g: np.ndarray, J0: float, B0: float, modes0: np.ndarray) -> float:
    """The delay (s) from the phase slope of G / G_rational over the top third of the band."""
    rational0 = _evaluate(omega, J0, B0, modes0, 0.0)
    phase = np.unwrap(np.angle(g / rational0))
    top = omega >= omega[0] + (2.0 / 3.0) * (omega[-1] - omega[0])
    if np.count_nonzero(top) < 3:
        top = np.arange(omega.size) >= omega.size - 3
    slope = np.polyfit(omega[top], phase[top], 1)[0]
    return max(0.0, -float(slope))


def _unpack(x: np.ndarray, n: int, w_hi: float) -> tuple[float, float, np.ndarray, float]:
    """(J, B, modes, delay) from the fit's variables x = [log J, B/J, per mode (log w_a, eta_a,
    log w_n, eta_n), delay * w_hi]."""
    J = np.exp(x[0])
    m = x[2: 2 + 4 * n].reshape(n, 4)
    modes = np.column_stack([np.exp(m[:, 0]), m[:, 1], np.exp(m[:, 2]), m[:, 3]]) if n else np.zeros((0, 4))
    return J, J * x[1], modes, x[-1] / w_hi


def _log_residual(x: np.ndarray, omega: np.ndarray, g: np.ndarray, n: int, w_hi: float) -> np.ndarray:
    """log(G_fit / G_meas), real and imaginary parts stacked."""
    J, B, modes, delay = _unpack(x, n, w_hi)
    r = np.log(_evaluate(omega, J, B, modes, delay) / g)
    return np.concatenate([r.real, r.imag])


def _log_jacobian(x: np.ndarray, omega: np.ndarray, g: np.ndarray, n: int, w_hi: float) -> np.ndarray:
    """d log G / dx in closed form (log G is a sum of logs); the wrapped phase has the same
    derivative as the phase. Far fewer model evaluations than finite differences."""
    s = 1j * omega
    c = x[1]
    cols = [np.full(omega.size, -1.0 + 0j), -s / (s**2 + c * s)]
    for k in range(n):
        la, ea, ln, en = x[2 + 4 * k: 6 + 4 * k]
        wa, wn = np.exp(la), np.exp(ln)
        qa = s**2 + 2 * ea * wa * s + wa**2
        qn = s**2 + 2 * en * wn * s + wn**2
        cols += [-2.0 + (2 * ea * wa * s + 2 * wa**2) / qa, 2 * wa * s / qa,
                 2.0 - (2 * en * wn * s + 2 * wn**2) / qn, -2 * wn * s / qn]
    cols.append(-s / w_hi)
    d = np.column_stack(cols)
    return np.vstack([d.real, d.imag])


def _filler_modes(found: list, count: int, w_lo: float, w_hi: float) -> list[tuple[float, float, float, float]]:
    """Near-neutral modes (w_a close to w_n) spread over the upper band, for modes the data does not show clearly."""
    top = max([m[2] for m in found], default=np.sqrt(w_lo * w_hi))
    centres = np.geomspace(min(top * 1.5, 0.8 * w_hi), 0.8 * w_hi, count)
    return [(float(0.9 * w), 0.2, float(w), 0.2) for w in centres]
