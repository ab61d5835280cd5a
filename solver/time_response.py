"""Closed-loop step responses computed from FRF data: reference step and load-disturbance step.

For a loop u = C (r - y), y = G (u + d) (G: torque -> angle, rad/Nm; C: angle error -> torque,
Nm/rad) the two responses an engineer checks are

- the reference step, y for a unit step of r: T / s with T = G C / (1 + G C) (rad per rad);
- the load-disturbance step, y for a unit torque step d at the plant input: G S / s with the
  process sensitivity G S = G / (1 + G C) (rad per Nm).

Measured data give G only on its lines, so the response is an estimate from the data, not a
simulation of a model: G is interpolated onto a uniform frequency grid (log-magnitude and
unwrapped phase, linear in log frequency), continued below the lowest line by the plant's
low-frequency asymptote (as the Nyquist test continues it, :func:`.analysis.low_frequency_extension`),
the controller is evaluated exactly on the grid, and the impulse response (inverse real FFT of T,
or of G S) is integrated to the step. Its limits:

- the time step is 1 / (2 f_max) with f_max the data's top line, and the band's top fifth is
  tapered (half a Hann window) so that the cut-off does not ring: the response is seen through a
  low-pass at the data's top, faster details are not resolved;
- the inverse FFT is periodic with period ``PERIOD_FACTOR`` times the shown duration: a tail
  slower than that (a closed-loop pole far below the data) folds back onto the start;
- a resonance narrower than the spacing of the data lines is missed by the interpolation;
- only a stable closed loop has a step response; for an unstable one the numbers mean nothing
  (the dashboard shows stable configurations only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .analysis import DC_FACTOR, estimate_integrators
from .controller import Controller
from .frf import FRFConfig, FRFData

# the inverse FFT's period, in multiples of the duration shown (the rest is where tails decay)
PERIOD_FACTOR = 4.0
# the fraction of the band under the taper at its top
TAPER_FRACTION = 0.2
# the duration shown by default, in periods of the slowest configuration's crossover
CROSSOVER_PERIODS = 5.0
MAX_GRID_POINTS = 2**20


@dataclass(frozen=True)
class StepResponse:
    """The two step responses of one configuration's closed loop.

    Attributes
    ----------
    name : str
        The configuration.
    theta : float or None
        Its scheduling value (inertia).
    t_s : ndarray (K,)
        Time from the step, s (uniform, from 0).
    reference_rad_per_rad : ndarray (K,)
        Angle y after a unit step of the reference r (tends to T(0), 1 with integral action in the loop).
    disturbance_rad_per_nm : ndarray (K,)
        Angle y after a unit torque step d at the plant input (tends to G S(0): 1 / C(0) for an
        integrating plant without integrator in C, 0 with one).
    """

    name: str
    theta: float | None
    t_s: np.ndarray
    reference_rad_per_rad: np.ndarray
    disturbance_rad_per_nm: np.ndarray


def default_duration_s(crossover_hz: float) -> float:
    """The duration shown by default: ``CROSSOVER_PERIODS`` periods of the (slowest) crossover."""
    if not (np.isfinite(crossover_hz) and crossover_hz > 0):
        raise ValueError(f"crossover {crossover_hz} Hz must be a positive number")
    return CROSSOVER_PERIODS / crossover_hz


def _plant_on_grid(config: FRFConfig, freq_hz: np.ndarray, integrators: int) -> np.ndarray:
    """G on ``freq_hz`` (first entry 0, taken DC_FACTOR below the lowest line): interpolated in
    log-magnitude and unwrapped phase against log frequency inside the data, the asymptote
    G(f0) (f0 / f)^m below it, the top line's value above it (tapered away there)."""
    f0 = config.freq_hz[0]
    f = np.maximum(freq_hz, f0 * DC_FACTOR)
    log_f = np.log(config.freq_hz)
    log_mag = np.interp(np.log(f), log_f, np.log(np.abs(config.response)))
    phase = np.interp(np.log(f), log_f, np.unwrap(np.angle(config.response)))
    below = f < f0
    # below the data: |G| grows by m decades per decade at the lowest line's phase (np.interp
    # holds the phase there already)
    log_mag[below] = np.log(abs(config.response[0])) + integrators * np.log(f0 / f[below])
    return np.exp(log_mag + 1j * phase)


def _taper(freq_hz: np.ndarray, f_max_hz: float) -> np.ndarray:
    """1 up to (1 - TAPER_FRACTION) f_max, half a Hann window down to 0 at f_max, 0 above."""
    start = (1.0 - TAPER_FRACTION) * f_max_hz
    x = np.clip((freq_hz - start) / (f_max_hz - start), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * x))


def _steps_from_frequency(responses: np.ndarray, fs_hz: float, n: int) -> np.ndarray:
    """Step responses (rows) from frequency responses (rows) on the rfft grid of ``n`` samples at
    ``fs_hz``: the impulse response by the inverse real FFT, integrated by the trapezoid rule."""
    impulse = fs_hz * np.fft.irfft(responses, n=n, axis=-1)
    dt = 1.0 / fs_hz
    return dt * (np.cumsum(impulse, axis=-1) - 0.5 * (impulse + impulse[..., :1]))


def step_response(controller: Controller, config: FRFConfig, duration_s: float,
                  plant_integrators: int | None = None) -> StepResponse:
    """The reference and load-disturbance steps of ``controller`` on one configuration's data.

    Parameters
    ----------
    controller : Controller
        C(s), or C(z) (then evaluated at exp(j w ts), the drive's controller between samples).
    config : FRFConfig
        The plant's data G (torque -> angle).
    duration_s : float
        How long after the step to return (the computation covers ``PERIOD_FACTOR`` times it).
    plant_integrators : int, optional
        The plant's integrators at the low end (default: read off the data's phase,
        :func:`.analysis.estimate_integrators`).

    Returns
    -------
    StepResponse
        Sampled at 1 / (2 f_max), f_max the data's top line (see the module docstring for the
        limits).

    Raises
    ------
    ValueError
        For a duration that is not positive or needs more than ``MAX_GRID_POINTS`` samples.
    """
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"step response duration {duration_s} s must be a positive number")
    f_max = float(config.freq_hz[-1])
    period_s = PERIOD_FACTOR * duration_s
    k = int(np.ceil(f_max * period_s))  # grid lines k / period up to f_max
    n = 2 * k
    if n > MAX_GRID_POINTS:
        raise ValueError(f"configuration '{config.name}': a {duration_s:g} s step response with data up to "
                         f"{f_max:g} Hz needs {n} samples, more than {MAX_GRID_POINTS}; shorten the duration")
    freq = np.arange(k + 1) / period_s
    m = estimate_integrators(config) if plant_integrators is None else plant_integrators
    g = _plant_on_grid(config, freq, m)
    w = 2 * np.pi * np.maximum(freq, config.freq_hz[0] * DC_FACTOR)
    with np.errstate(all="ignore"):  # a controller integrator at the DC point: 1/G + C there is huge, T -> 1
        c = controller.evaluate(w)
        inv_g = 1.0 / g
        t_fr = c / (inv_g + c)
        gs_fr = 1.0 / (inv_g + c)
    taper = _taper(freq, f_max)
    fs = n / period_s
    steps = _steps_from_frequency(np.vstack([t_fr * taper, gs_fr * taper]), fs, n)
    shown = int(np.floor(duration_s * fs)) + 1
    t = np.arange(shown) / fs
    return StepResponse(config.name, config.theta, t, steps[0, :shown], steps[1, :shown])


def step_responses(controller: Controller, frf: FRFData, duration_s: float | None = None,
                   crossovers_hz: list[float | None] | None = None) -> list[StepResponse]:
    """:func:`step_response` for every configuration, on one duration.

    Parameters
    ----------
    controller : Controller
    frf : FRFData
    duration_s : float, optional
        Default: :func:`default_duration_s` of the slowest of ``crossovers_hz``.
    crossovers_hz : list of float or None, optional
        Each configuration's crossover (``ConfigAnalysis.crossover_hz``); needed without
        ``duration_s``. Configurations without one (the loop never crosses 1) are left out of the
        default.

    Raises
    ------
    ValueError
        Without a duration and without any crossover to take it from.
    """
    if duration_s is None:
        found = [f for f in (crossovers_hz or []) if f is not None and np.isfinite(f) and f > 0]
        if not found:
            raise ValueError("no step response duration: give duration_s, or crossovers of the loop (none crosses |L| = 1)")
        duration_s = default_duration_s(min(found))
    return [step_response(controller, c, duration_s) for c in frf.configs]
