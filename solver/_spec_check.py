"""The spec check: each spec term's activity at every point, one tolerance, and zeta.

Every design method and every check (the synthesis on its flattened data, the analysis of a
design on the data, the baselines, the reference solver, the check on the true plants) weighs
the spec with :func:`activities` and passes it to :data:`SPEC_TOL`. The loop is given as a
fraction L = GN / D (the synthesis' polynomial values, or D = 1 and GN = L for a controller's
response on data), so that every caller evaluates the same expressions.
"""

from __future__ import annotations

import numpy as np

from .specs import Spec

# A spec term holds where its activity is at most 1 + SPEC_TOL: the solvers meet their bounds
# to about this relative accuracy, and a design that meets them must not be reported as missing them.
SPEC_TOL = 1e-6

# The terms in words, for messages.
TERM_NAMES = {
    "margin": "margin circle",
    "T": "|W_T T|",
    "U": "|W_U U|",
    "GS": "|K G S|",
}


def activities(spec: Spec, omega_rad_s: np.ndarray, d, gn, n, g=None, gain_scale: float = 1.0,
               abs_w_t: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Each spec term's left side over its right side (<= 1 where it holds), at every point.

    Parameters
    ----------
    spec : Spec
    omega_rad_s : ndarray
        The points' frequencies (rad/s), broadcast against the values.
    d, gn : ndarray or float
        Denominator and numerator of the loop gain L = gn / d (d = 1, gn = L for a loop on data).
    n : ndarray
        The controller's numerator on the same scale as d (C = gain_scale n / d).
    g : ndarray, optional
        The plant's response (unscaled), needed only for a spec with a stiffness K.
    gain_scale : float
        The factor between ``n / d`` and the controller's response (1 for a loop on data).
    abs_w_t : ndarray, optional
        |W_T| at ``omega_rad_s``, when the caller has it (the synthesis asks on the same points
        every iteration); computed here otherwise.

    Returns
    -------
    dict of str to ndarray
        ``margin``: r_m |D| / |GN + sigma D| (the margin circle |L + sigma| >= r_m); ``T``:
        |W_T| |GN| / |D + GN|; ``U`` (alpha > 0): alpha |C S|; ``GS`` (stiffness > 0): K |G S|.
    """
    return activities_and_moduli(spec, omega_rad_s, d, gn, n, g, gain_scale, abs_w_t)[0]


def activities_and_moduli(spec: Spec, omega_rad_s: np.ndarray, d, gn, n, g=None, gain_scale: float = 1.0,
                          abs_w_t: np.ndarray | None = None) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """:func:`activities`, and the |D| and |P| = |D + GN| it computed them from (for a caller that
    needs them as well: the synthesis' S term)."""
    abs_d = np.abs(d)
    abs_p = np.abs(d + gn)
    act = {
        "margin": spec.r_m * abs_d / np.abs(gn + spec.sigma * d),
        "T": (np.abs(spec.w_t(omega_rad_s)) if abs_w_t is None else abs_w_t) * np.abs(gn) / abs_p,
    }
    if spec.alpha > 0:
        act["U"] = spec.alpha * gain_scale * np.abs(n) / abs_p
    if spec.stiffness > 0:
        act["GS"] = (spec.stiffness / gain_scale) * np.abs(g) * abs_d / abs_p
    return act, abs_d, abs_p


def violated(act: dict[str, np.ndarray]) -> dict[str, int]:
    """The terms of ``act`` (:func:`activities` on one configuration) that exceed 1 + SPEC_TOL,
    each with the index of its worst point."""
    return {name: int(np.argmax(a)) for name, a in act.items() if np.max(a) > 1 + SPEC_TOL}


def meets(act: dict[str, np.ndarray]) -> bool:
    """True when every term of ``act`` holds at every point (to SPEC_TOL)."""
    return all(np.all(a <= 1 + SPEC_TOL) for a in act.values())


def zeta_rad_s(omega_rad_s: np.ndarray, d, gn) -> float:
    """The largest zeta with |zeta / (j w) S| <= 1 at the given points: min w |D + GN| / |D|."""
    return float(np.min(omega_rad_s * np.abs(d + gn) / np.abs(d)))
