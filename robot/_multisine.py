"""Periodic multisine excitation on a log-spaced subset of the period's harmonics.

Two phase choices: Schroeder phases (a low crest factor, one deterministic signal) and random
phases (one realization per seed). Measuring through a nonlinearity such as Coulomb friction
needs random phases: averaged over realizations, the FRF estimate converges to the best linear
approximation, whereas a Schroeder multisine (a disguised chirp) piles the nonlinear
distortions coherently onto particular lines, which no amount of period averaging removes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Multisine:
    """One period of a multisine, repeated.

    Attributes
    ----------
    ts_s : float
        Sample time.
    period_samples : int
        Samples per period; the frequency resolution is 1 / (period_samples ts_s).
    lines : ndarray of int
        Excited harmonics (DFT bins of one period), increasing.
    amplitudes : ndarray
        Amplitude of every excited line (same shape as ``lines``).
    phases_rad : ndarray
        Phases of the lines.
    """

    ts_s: float
    period_samples: int
    lines: np.ndarray
    amplitudes: np.ndarray
    phases_rad: np.ndarray

    @property
    def period_s(self) -> float:
        return self.period_samples * self.ts_s

    @property
    def freq_hz(self) -> np.ndarray:
        """Frequencies of the excited lines."""
        return self.lines / self.period_s

    @property
    def line_spectrum(self) -> np.ndarray:
        """The DFT of one period at ``lines`` (numpy's ``rfft`` scaling)."""
        return 0.5 * self.period_samples * self.amplitudes * np.exp(1j * self.phases_rad)

    def period(self) -> np.ndarray:
        """One period of the signal (exactly periodic)."""
        spec = np.zeros(self.period_samples // 2 + 1, dtype=complex)
        spec[self.lines] = self.line_spectrum
        return np.fft.irfft(spec, n=self.period_samples)

    def signal(self, n_periods: int, lead_samples: int = 0) -> np.ndarray:
        """``n_periods`` periods back to back, preceded by the last ``lead_samples`` of a period.

        The lead-in (a cyclic prefix) lets the transient decay before the first whole period
        while the signal stays periodic.
        """
        one = self.period()
        lead = int(lead_samples)
        if not 0 <= lead <= one.size:
            raise ValueError(f"lead-in of {lead} samples must be 0..{one.size} (one period)")
        return np.concatenate([one[one.size - lead:], np.tile(one, int(n_periods))])


def log_lines(period_samples: int, ts_s: float, f_min_hz: float, f_max_hz: float, n_lines: int) -> np.ndarray:
    """``n_lines`` log-spaced harmonics of 1/(period_samples ts_s) in [f_min_hz, f_max_hz].

    At the low end, where the log spacing is finer than the resolution, every harmonic is taken.
    """
    df = 1.0 / (period_samples * ts_s)
    k_min = max(1, int(np.ceil(f_min_hz / df - 1e-9)))
    k_max = min(period_samples // 2 - 1, int(np.floor(f_max_hz / df + 1e-9)))
    if k_max < k_min:
        raise ValueError(f"no harmonic of {df:g} Hz lies in [{f_min_hz}, {f_max_hz}] Hz; lengthen the period")
    n_lines = min(int(n_lines), k_max - k_min + 1)
    ask = n_lines
    while True:  # rounding to harmonics merges low lines; ask for more until n_lines remain
        lines = np.unique(np.round(np.geomspace(k_min, k_max, ask)).astype(int))
        if lines.size >= n_lines:
            return lines
        ask += max(1, n_lines - lines.size)


def schroeder_multisine(ts_s: float = 0.001, period_s: float = 10.0, f_min_hz: float = 0.1,
                        f_max_hz: float = 100.0, n_lines: int = 200, rms: float = 1.0) -> Multisine:
    """A flat multisine with ``n_lines`` log-spaced lines in [f_min_hz, f_max_hz] and RMS ``rms``.

    Phases follow Schroeder, phi_i = -pi i (i - 1) / F over the F excited lines, for a low crest
    factor. For linear systems; see the module docstring for nonlinear ones.
    """
    period_samples = int(round(period_s / ts_s))
    lines = log_lines(period_samples, ts_s, f_min_hz, f_max_hz, n_lines)
    count = lines.size
    i = np.arange(1, count + 1)
    phases = -np.pi * i * (i - 1) / count
    amplitudes = np.full(count, rms * np.sqrt(2.0 / count))
    return Multisine(ts_s, period_samples, lines, amplitudes, phases)


def random_phase_multisine(rng: np.random.Generator, ts_s: float = 0.001, period_s: float = 10.0,
                           f_min_hz: float = 0.1, f_max_hz: float = 100.0, n_lines: int = 200, rms: float = 1.0,
                           boost_below_hz: float = 0.0) -> Multisine:
    """A multisine on the lines of :func:`schroeder_multisine`, with phases uniform in [0, 2 pi).

    Parameters
    ----------
    rng : numpy Generator
        Draws the phases (one realization per call).
    rms : float
        RMS the signal would have with a flat amplitude spectrum; every line at or above
        ``boost_below_hz`` has that flat amplitude, rms sqrt(2 / F).
    boost_below_hz : float
        Lines below this frequency get the flat amplitude times ``boost_below_hz / f``: more
        torque where a position-holding loop leaves little of it at the plant input (0: flat).
    """
    period_samples = int(round(period_s / ts_s))
    lines = log_lines(period_samples, ts_s, f_min_hz, f_max_hz, n_lines)
    freq = lines / (period_samples * ts_s)
    boost = np.maximum(1.0, float(boost_below_hz) / freq)
    amplitudes = rms * np.sqrt(2.0 / lines.size) * boost
    phases = rng.uniform(0.0, 2 * np.pi, lines.size)
    return Multisine(ts_s, period_samples, lines, amplitudes, phases)
