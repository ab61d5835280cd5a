"""The plant between data lines: what the data show there, so that the spec can be held between lines.

The synthesis holds its constraints at points between neighbouring data lines as well as at the
lines (docs/method.md, "Between the lines"). There the controller is known exactly but the plant is
not; this module gives the estimate used for it: log-magnitude and unwrapped phase interpolated
linearly in log frequency between the two neighbouring lines. It adds no peak, notch or pole that
the lines do not show, so it can neither invent a resonance nor hide one the lines show; a loop
that slips through the margin circle between two lines on this estimate does so on the data's own
trend (fjrtune.solver._true_plant_check.true_check judges a design against the same estimate).
Frequencies in rad/s.
"""

from __future__ import annotations

import numpy as np

# Points are held between neighbouring lines at most this far apart in log frequency (2.5 %), and
# at least one in every interval. The narrowest feature of the loop that the data do not pin down
# is the controller's own resonance: its poles keep a damping ratio of at least 0.1
# (loop_data.MIN_POLE_DAMPING), so |C| changes over a relative band of about 2 x 0.1 = 20 % around
# them, eight held points across it. The spacing is set in frequency, not per interval, so coarse
# data get more points between their lines and dense data fewer.
BETWEEN_LOG_SPACING = 0.025


def between_lines(omega_rad_s: np.ndarray, response: np.ndarray, max_log_spacing: float = BETWEEN_LOG_SPACING) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies between each pair of neighbouring lines and the plant's estimate there.

    Parameters
    ----------
    omega_rad_s : ndarray (N,)
        Strictly increasing line frequencies of one configuration.
    response : ndarray (N,), complex
        The measured response at the lines.
    max_log_spacing : float
        The largest step in ln(w) between held points (lines included); at least one point in
        every interval. 0: no points.

    Returns
    -------
    omega_rad_s : ndarray
        Increasing; each interval's points equally spaced in log frequency strictly inside it.
    response : ndarray, complex
        exp(log|G| + j arg G) with log|G| and the unwrapped phase linear in log w between the
        two neighbouring lines.
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    g = np.asarray(response, dtype=complex)
    if max_log_spacing <= 0 or omega.size < 2:
        return np.zeros(0), np.zeros(0, dtype=complex)
    logw = np.log(omega)
    logmag = np.log(np.abs(g))
    # unwrapped: between two lines the phase takes the shorter way round, which is all the data say
    phase = np.unwrap(np.angle(g))
    count = np.maximum(1, np.ceil(np.diff(logw) / max_log_spacing).astype(int) - 1)
    k = np.repeat(np.arange(omega.size - 1), count)
    j = np.arange(k.size) - np.repeat(np.cumsum(count) - count, count) + 1  # 1..count within each interval
    f = j / (count[k] + 1)
    w = np.exp(logw[k] + f * (logw[k + 1] - logw[k]))
    mag = logmag[k] + f * (logmag[k + 1] - logmag[k])
    ph = phase[k] + f * (phase[k + 1] - phase[k])
    return w, np.exp(mag + 1j * ph)
