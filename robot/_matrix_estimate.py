"""Matrix FRF estimation from orthogonal random-phase multisine experiments.

All n inputs are excited at once, in blocks of n experiments: within a block, input i's
multisine in experiment m has the block's random phases phi_i(k) + 2 pi i m / n, so that at every
line R = diag(A e^(j phi)) F with F the n x n DFT matrix: R is perfectly conditioned and the
columns of G separate. The plant follows from the n experiments per line (the multiple-input
best linear approximation; Pintelon and Schoukens, *System Identification*, 2nd ed., ch. 3):

    G = Y U^-1 = (Y R^-1)(U R^-1)^-1,   Y, U, R: n x n matrices, one column per experiment.

(Y R^-1) and (U R^-1) are averaged over blocks before the division (the closed-loop indirect
estimate, unbiased by the loop's noise); the spread of the per-block estimates gives its
standard deviation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ._multisine import Multisine, random_phase_multisine


@dataclass(frozen=True)
class MatrixEstimate:
    """The matrix FRF at the excited lines of one pose.

    Attributes
    ----------
    freq_hz : ndarray (K,)
    response : ndarray (K, p, n)
        Output p per unit of input n.
    std : ndarray (K, p, n)
        Standard deviation of ``response`` from the spread of the per-block estimates (nan with
        one block).
    n_blocks : int
    """

    freq_hz: np.ndarray
    response: np.ndarray
    std: np.ndarray
    n_blocks: int



def orthogonal_multisines(rng: np.random.Generator, n_blocks: int, ts_s: float, period_s: float, f_min_hz: float,
                          f_max_hz: float, n_lines: int, rms_nm: Sequence[float],
                          boost_below_hz: float = 0.0) -> list[list[Multisine]]:
    """Orthogonal random-phase multisines: per experiment, one multisine per input.

    Parameters
    ----------
    rng : numpy Generator
        Draws each block's phases.
    n_blocks : int
        Blocks of n = ``len(rms_nm)`` experiments.
    rms_nm : sequence of float
        Per input, the rms of :func:`.multisine.random_phase_multisine` (same lines and boost).

    Returns
    -------
    list of list of Multisine
        ``n_blocks * n`` experiments in recording order, each a list of n multisines; in block
        b, experiment m, input i has phases phi_bi + 2 pi i m / n.
    """
    n = len(rms_nm)
    out = []
    for _ in range(int(n_blocks)):
        base = [random_phase_multisine(rng, ts_s, period_s, f_min_hz, f_max_hz, n_lines, rms, boost_below_hz)
                for rms in rms_nm]
        for m in range(n):
            out.append([dataclasses.replace(b, phases_rad=b.phases_rad + 2 * np.pi * i * m / n)
                        for i, b in enumerate(base)])
    return out


def orthogonal_frf(u: np.ndarray, y: np.ndarray, experiments: Sequence[Sequence[Multisine]], n_periods: int,
                   lead_samples: int, where: str = "record") -> MatrixEstimate:
    """Matrix FRF from blocks of orthogonal multisine experiments recorded back to back.

    Parameters
    ----------
    u : ndarray (T, n)
        Plant inputs (the commanded torques).
    y : ndarray (T, p)
        Plant outputs.
    experiments : sequence of sequences of Multisine
        As :func:`orthogonal_multisines` returns them: blocks of n experiments, n multisines each.
    n_periods, lead_samples : int
        Per experiment: ``lead_samples`` of cyclic prefix (dropped) and ``n_periods`` periods.
    where : str
        Name of the record for error messages.

    Returns
    -------
    MatrixEstimate
        G = mean_b(Y_b R_b^-1) mean_b(U_b R_b^-1)^-1 at the excited lines.
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(experiments[0])
    first = experiments[0][0]
    n_per, lines = first.period_samples, first.lines
    if len(experiments) % n or any(len(e) != n for e in experiments):
        raise ValueError(f"{where}: {len(experiments)} experiments of {n} inputs; need whole blocks of {n} experiments")
    if any(s.period_samples != n_per or not np.array_equal(s.lines, lines) for e in experiments for s in e):
        raise ValueError(f"{where}: all multisines must share the period and the excited lines")
    block = int(lead_samples) + int(n_periods) * n_per
    n_exp = len(experiments)
    if u.shape != (n_exp * block, n) or y.shape[0] != u.shape[0]:
        raise ValueError(f"{where}: inputs {u.shape} and outputs {y.shape}; {n_exp} experiments of {lead_samples} + "
                         f"{n_periods} x {n_per} samples and {n} inputs need ({n_exp * block}, {n})")

    def spectra(x: np.ndarray) -> np.ndarray:
        """(experiments, lines, channels): period-averaged spectra at the excited lines."""
        seg = x.reshape(n_exp, block, -1)[:, int(lead_samples):]
        mean = seg.reshape(n_exp, int(n_periods), n_per, -1).mean(axis=1)
        return np.fft.rfft(mean, axis=1)[:, lines]

    n_blocks = n_exp // n
    # (blocks, K, channel, experiment in block)
    us = spectra(u).reshape(n_blocks, n, lines.size, n).transpose(0, 2, 3, 1)
    ys = spectra(y).reshape(n_blocks, n, lines.size, -1).transpose(0, 2, 3, 1)
    rs = np.array([[s.line_spectrum for s in e] for e in experiments]).reshape(n_blocks, n, n, lines.size)
    rs = rs.transpose(0, 3, 2, 1)

    def right_divide(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a b^-1 over the leading axes."""
        return np.swapaxes(np.linalg.solve(np.swapaxes(b, -1, -2), np.swapaxes(a, -1, -2)), -1, -2)

    u_r, y_r = right_divide(us, rs), right_divide(ys, rs)
    if np.any(np.linalg.cond(u_r.mean(axis=0)) > 1e12):
        raise ValueError(f"{where}: the inputs do not separate at some line (U R^-1 is singular); is every "
                         "joint excited?")
    g = right_divide(y_r.mean(axis=0), u_r.mean(axis=0))
    if n_blocks > 1:
        per_block = right_divide(y_r, u_r)
        std = np.sqrt(np.sum(np.abs(per_block - per_block.mean(axis=0)) ** 2, axis=0) / ((n_blocks - 1) * n_blocks))
    else:
        std = np.full(g.shape, np.nan)
    return MatrixEstimate(first.freq_hz, g, std, n_blocks)

