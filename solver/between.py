"""The plant between data lines: what the data show there, so that the spec can be held between lines.

The synthesis holds its constraints at points between neighbouring data lines as well as at the
lines (docs/method.md, "Between the lines"). There the controller is known exactly but the plant is
not; this module gives the estimate used for it: log-magnitude and unwrapped phase interpolated
linearly in log frequency between the two neighbouring lines. It adds no peak, notch or pole that
the lines do not show, so it can neither invent a resonance nor hide one the lines show; a loop
that slips through the margin circle between two lines on this estimate does so on the data's own
trend (fjrtune.solver.verify.true_check judges a design against the same estimate).
Frequencies in rad/s.
"""

from __future__ import annotations

import numpy as np

# Points held between each pair of neighbouring lines (equally spaced in log frequency): the
# interval is cut into BETWEEN_POINTS + 1 parts. 3 keeps the loop's change between held points
# at a quarter of its change between lines, so that what the points miss (about 1/32 of the
# curvature term of one interval for a smooth loop) is small next to the 1 % noise of the data.
BETWEEN_POINTS = 3


def between_lines(omega_rad_s: np.ndarray, response: np.ndarray, points: int = BETWEEN_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies between each pair of neighbouring lines and the plant's estimate there.

    Parameters
    ----------
    omega_rad_s : ndarray (N,)
        Strictly increasing line frequencies of one configuration.
    response : ndarray (N,), complex
        The measured response at the lines.
    points : int
        Points per interval (>= 0), log-spaced strictly inside it.

    Returns
    -------
    omega_rad_s : ndarray ((N - 1) * points,)
        Increasing; interval k's points lie strictly between lines k and k + 1.
    response : ndarray, complex
        exp(log|G| + j arg G) with log|G| and the unwrapped phase linear in log w between the
        two neighbouring lines.
    """
    omega = np.asarray(omega_rad_s, dtype=float)
    g = np.asarray(response, dtype=complex)
    if points <= 0 or omega.size < 2:
        return np.zeros(0), np.zeros(0, dtype=complex)
    frac = np.arange(1, points + 1) / (points + 1)
    logw = np.log(omega)
    logmag = np.log(np.abs(g))
    # unwrapped: between two lines the phase takes the shorter way round, which is all the data say
    phase = np.unwrap(np.angle(g))
    k = np.repeat(np.arange(omega.size - 1), points)
    f = np.tile(frac, omega.size - 1)
    w = np.exp(logw[k] + f * (logw[k + 1] - logw[k]))
    mag = logmag[k] + f * (logmag[k + 1] - logmag[k])
    ph = phase[k] + f * (phase[k + 1] - phase[k])
    return w, np.exp(mag + 1j * ph)
