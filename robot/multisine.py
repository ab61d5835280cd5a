"""Periodic Schroeder multisine excitation on a log-spaced subset of the period's harmonics."""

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
    amplitude : float
        Amplitude of every excited line.
    phases_rad : ndarray
        Schroeder phases of the lines.
    """

    ts_s: float
    period_samples: int
    lines: np.ndarray
    amplitude: float
    phases_rad: np.ndarray

    @property
    def period_s(self) -> float:
        return self.period_samples * self.ts_s

    @property
    def freq_hz(self) -> np.ndarray:
        """Frequencies of the excited lines."""
        return self.lines / self.period_s

    def period(self) -> np.ndarray:
        """One period of the signal (exactly periodic)."""
        spec = np.zeros(self.period_samples // 2 + 1, dtype=complex)
        spec[self.lines] = 0.5 * self.period_samples * self.amplitude * np.exp(1j * self.phases_rad)
        return np.fft.irfft(spec, n=self.period_samples)

    def signal(self, n_periods: int) -> np.ndarray:
        """``n_periods`` periods back to back."""
        return np.tile(self.period(), int(n_periods))


def schroeder_multisine(ts_s: float = 0.001, period_s: float = 10.0, f_min_hz: float = 0.1,
                        f_max_hz: float = 100.0, n_lines: int = 200, rms: float = 1.0) -> Multisine:
    """A multisine with ``n_lines`` log-spaced lines in [f_min_hz, f_max_hz] and RMS ``rms``.

    Harmonics of 1/period_s are used, so at the low end every harmonic is excited. Phases follow
    Schroeder, phi_i = -pi i (i - 1) / F over the F excited lines, for a low crest factor.
    """
    period_samples = int(round(period_s / ts_s))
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
            break
        ask += max(1, n_lines - lines.size)
    count = lines.size
    i = np.arange(1, count + 1)
    phases = -np.pi * i * (i - 1) / count
    amplitude = rms * np.sqrt(2.0 / count)
    return Multisine(ts_s, period_samples, lines, amplitude, phases)
