"""FRF data flattened for synthesis: every (configuration, frequency) point as a row of linear maps.

For the coefficient vector x = [h; t] of a :class:`~fjrtune.solver.controller.Structure`, the
complex values N, D, G N, P = D + G N and X = G N + sigma D at every point are ``row @ x``.
The points are the data lines, when built with ``between > 0`` points between neighbouring
lines with the plant estimated there (fjrtune.solver._between), and below each configuration's
lowest line the plant's asymptote (fjrtune.solver.analysis.spec_extension), in frequency order per
configuration; ``line`` and ``measured`` tell them apart. Frequencies in rad/s; G is scaled by ``gain_scale`` so
that |G N| and |D| are of the same order.
"""

from __future__ import annotations

import itertools
import math
import threading
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from .controller import Controller, Structure
from .frf import FRFData
from .analysis import (DC_FACTOR, LOW_EXTENSION_POINTS, estimate_integrators, low_frequency_extension,
                       spec_extension)
from . import _spec_check as spec_check
from ._between import BETWEEN_LOG_SPACING, between_lines
from .specs import Spec

# |L| at each configuration's highest measured frequency is held at or below this: the data say
# nothing above it, and the Nyquist test on the data assumes the loop has rolled off there.
TOP_LOOP_GAIN = 0.5
# Number of rows of :meth:`LoopData.root_rows` (padded with zero rows) before a discrete
# controller's 2^qn zero rows.
ROOT_ROWS = 16
# Points of the stability boundary (s = j w from 0 to infinity, or z = exp(j theta) from 0 to pi) on
# which the subproblem holds Re(conj(D_c) D) > 0 for the controller's free denominator.
BOUNDARY_POINTS = 64
# Every this-many-th point of the Nyquist test's low-frequency extension is always among the
# subproblem's Re(conj(P_c) P) > 0 rows; the others join them when a step would take them below the
# margin (constraint generation, fjrtune.solver.synthesis), and the exact check after each step
# takes all of them. Far from binding they cost the interior-point solver time (a quarter of a
# solve on 8 configurations) and change nothing.
LOW_STRIDE = 4
# A continuous controller's poles keep at least this damping ratio (when its start has it): the
# data cannot vouch for a lightly damped pole, above the band least of all.
MIN_POLE_DAMPING = 0.1
# The subproblem asks each stability row R @ x >= this (R @ x_c = 1 for most rows; the synthesis
# lowers the bound of a row that x_c itself meets with less); the exact check counts roots.
STABILITY_MARGIN = 1e-3
# How far in a root of D_c near the boundary of its region is moved for the stability rows
# (:meth:`LoopData.reference_denominator`): a fraction of a discrete disc's radius, or of damping.
BOUNDARY_GAP = 0.01
# A root counts as in its region to this much beyond the boundary (relative radius, or damping):
# a step that slides a root along the boundary leaves it there only to the solver's accuracy.
REGION_TOL = 1e-6
# With the spec held there, a controller's zeros may lie this many decades below the lowest line
# (a decade above the extension's end, so that the loop's turn below its lowest zero is still
# checked): on data that start near the heaviest configuration's crossover, a lead's zero held
# at the lowest line leaves no design that meets the spec (the two-mass joints of docs/method.md,
# "The low end of the data", from 0.5 Hz: the best design's zero lies at 0.01 Hz).
ZERO_FLOOR_DECADES = 1.0


@dataclass(frozen=True)
class LoopData:
    """Row matrices of all points of all configurations.

    Attributes
    ----------
    omega_rad_s : ndarray (K,)
        Increasing within each configuration (configurations one after the other).
    config_index : ndarray (K,) of int
    names : list of str
    n_row, d_row, gn_row : ndarray (K, n), complex
        N = n_row @ x, D = d_row @ x, G N = gn_row @ x (G scaled by ``gain_scale``).
    omega_scale, gain_scale : float
        The internal scalings of the s-basis and of the plant gain.
    line : ndarray (K,) of bool
        True at the data lines and the extension points below them, False at the points between
        lines (plant estimated there).
    measured : ndarray (K,) of bool
        True at the data lines and between them; False at the SPEC_EXTENSION_POINTS points of each
        configuration below its lowest line (the plant's asymptote there) and its w -> 0 point,
        first in its order.
    g : ndarray (K,), complex
        The plant at every point, scaled by ``gain_scale`` (gn_row = g n_row).
    s_point : ndarray (K,) of bool
        Where |W_S S| <= 1 is held and zeta read: the data lines, and the extension points of a
        configuration whose loop has an integrator (plant or controller; a type-0 loop's |S| tends
        to a constant, which no zeta / w bounds).
    between : float
        The largest log-frequency step of the points held between neighbouring lines
        (:func:`fjrtune.solver._between.between_lines`; 0: the data lines only).
    s_weight, s_floor : ndarray (K,) or None
        Per point, the factor of the S weight (zeta is then min over the ``s_point`` of
        w |P| / (s_weight |D|)) and a fixed crossover the S cone holds besides it: a gain-scheduled
        design's zeta is the worst ratio of each configuration's crossover to its own reference,
        never below its floor (fjrtune.solver.scheduled_synthesis). None: factor 1, no floor.
    spec_relax : ndarray (K,) or None
        Per point, a factor >= 1 by which the spec's bounds (margin, T, U, G S, roll-off) are
        loosened there (a scheduled design's FRFs interpolated between configurations). None: 1.
    """

    structure: Structure
    omega_rad_s: np.ndarray
    config_index: np.ndarray
    names: list[str]
    n_row: np.ndarray
    d_row: np.ndarray
    gn_row: np.ndarray
    omega_scale: float
    gain_scale: float
    low_n_row: np.ndarray
    low_d_row: np.ndarray
    low_g: np.ndarray
    integrators: list[int]
    dc_n_row: np.ndarray
    dc_d_row: np.ndarray
    dc_g: np.ndarray
    line: np.ndarray
    measured: np.ndarray
    g: np.ndarray
    s_point: np.ndarray
    between: float = 0.0
    s_weight: np.ndarray | None = None
    s_floor: np.ndarray | None = None
    spec_relax: np.ndarray | None = None
    # the last few free denominators' roots (:meth:`_free_roots`)
    _roots_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    # rows and weights that depend only on the data and a spec's few numbers, made once per loop:
    # every iteration of every descent asks for them (:meth:`abs_w_t`, :meth:`margin_row`)
    _spec_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @cached_property
    def p_row(self) -> np.ndarray:
        """Rows of P = D + G N (the return difference's numerator) at every point."""
        return self.d_row + self.gn_row

    def margin_row(self, sigma: float) -> np.ndarray:
        """Rows of G N + sigma D (the margin circle's centre distance) at every point."""
        key = ("margin", sigma)
        rows = self._spec_cache.get(key)  # read once: the cache may be cleared meanwhile (kept_loops)
        if rows is None:
            rows = self._spec_cache[key] = self.gn_row + sigma * self.d_row
        return rows

    def abs_w_t(self, spec: Spec) -> np.ndarray:
        """|W_T| of ``spec`` at every point."""
        key = ("w_t", spec.tau_s, spec.n, spec.mt)
        w_t = self._spec_cache.get(key)
        if w_t is None:
            w_t = self._spec_cache[key] = np.abs(spec.w_t(self.omega_rad_s))
        return w_t

    @cached_property
    def extension_p_rows(self) -> np.ndarray:
        """Rows of P = D + G N on the low-frequency extension, then at w -> 0 per configuration
        (the stability rows' second part, :meth:`with_extension_rows`)."""
        return np.vstack([self.low_d_row + self.low_g[:, None] * self.low_n_row, self.dc_d_row + self.dc_g[:, None] * self.dc_n_row])

    @cached_property
    def same_as_next(self) -> np.ndarray:
        """(K - 1,) of bool: point k and point k + 1 belong to the same configuration."""
        return self.config_index[1:] == self.config_index[:-1]

    @cached_property
    def top_index(self) -> np.ndarray:
        """Index of each configuration's highest frequency (computed once: every iteration asks)."""
        return np.flatnonzero(np.r_[self.config_index[1:] != self.config_index[:-1], True])

    @classmethod
    def build(cls, frf: FRFData, structure: Structure, between: float = 0.0, scales: tuple[float, float] | None = None) -> "LoopData":
        """Flatten ``frf`` for ``structure``; choose the scalings from the data lines (or take
        ``scales`` = (omega_scale, gain_scale), so that coefficient vectors carry over from
        another LoopData).

        With ``between > 0`` points are added between neighbouring lines of each configuration, at
        most ``between`` apart in ln(w) and at least one per interval, with the plant estimated
        there by :func:`fjrtune.solver._between.between_lines` (the synthesis holds the spec on
        them; zeta, the roll-off and the Nyquist test stay on the lines).
        """
        omega = np.concatenate([c.omega_rad_s for c in frf.configs])
        g = np.concatenate([c.response for c in frf.configs])
        index = np.concatenate([np.full(c.freq_hz.size, i) for i, c in enumerate(frf.configs)])
        line = np.ones(omega.size, dtype=bool)
        if structure.ts_s is not None:
            nyquist = np.pi / structure.ts_s
            if omega.max() > nyquist * (1 + 1e-9):
                raise ValueError(
                    f"FRF data reaches {omega.max() / 2 / np.pi:g} Hz, above the Nyquist frequency "
                    f"{nyquist / 2 / np.pi:g} Hz of the sample time {structure.ts_s} s; use a shorter --ts"
                )
        # The geometric centre of the band keeps (s/omega_scale)^k between 1/r and r over a band of
        # ratio r^2, instead of spanning omega^k over many decades.
        omega_scale = float(np.sqrt(omega.min() * omega.max()))
        near = np.abs(np.log(omega / omega_scale)) <= np.log(3.0)
        if not np.any(near):
            near = np.ones_like(omega, dtype=bool)
        gain_scale = float(np.exp(-np.mean(np.log(np.abs(g[near])))))
        if scales is not None:
            omega_scale, gain_scale = (float(v) for v in scales)
        integrators = [estimate_integrators(c) for c in frf.configs]
        # each configuration's lines, the points between them and the extension below them
        parts = [between_lines(c.omega_rad_s, c.response, between) if between > 0 else (np.zeros(0), np.zeros(0, dtype=complex))
                 for c in frf.configs]
        spec_ext = [spec_extension(c, m) for c, m in zip(frf.configs, integrators)]
        omega = np.concatenate([np.r_[c.omega_rad_s, w, we] for c, (w, _), (we, _) in zip(frf.configs, parts, spec_ext)])
        g = np.concatenate([np.r_[c.response, gm, ge] for c, (_, gm), (_, ge) in zip(frf.configs, parts, spec_ext)])
        line = np.concatenate([np.r_[np.ones(c.freq_hz.size, dtype=bool), np.zeros(w.size, dtype=bool), np.ones(we.size, dtype=bool)]
                               for c, (w, _), (we, _) in zip(frf.configs, parts, spec_ext)])
        measured = np.concatenate([np.r_[np.ones(c.freq_hz.size + w.size, dtype=bool), np.zeros(we.size, dtype=bool)]
                                   for c, (w, _), (we, _) in zip(frf.configs, parts, spec_ext)])
        typed = np.array([m + int(structure.integrator) > 0 for m in integrators])
        index = np.concatenate([np.full(c.freq_hz.size + w.size + we.size, i) for i, (c, (w, _), (we, _)) in enumerate(zip(frf.configs, parts, spec_ext))])
        order = np.lexsort((omega, index))
        omega, g, line, measured, index = omega[order], g[order], line[order], measured[order], index[order]
        s_point = line & (measured | typed[index])
        bn, bd = structure.bases(omega, omega_scale)
        zn = np.zeros((omega.size, structure.qd + 1))
        zd = np.zeros((omega.size, structure.qn + 1))
        n_row = np.hstack([bn, zn])
        d_row = np.hstack([zd, bd])
        gn_row = (g * gain_scale)[:, None] * n_row
        # Rows of the Nyquist test's extension below each configuration's data (analysis module).
        ext = [low_frequency_extension(c, m) for c, m in zip(frf.configs, integrators)]
        low_bn, low_bd = structure.bases(np.concatenate([w for w, _ in ext]), omega_scale)
        low_n_row = np.hstack([low_bn, np.zeros((low_bn.shape[0], structure.qd + 1))])
        low_d_row = np.hstack([np.zeros((low_bd.shape[0], structure.qn + 1)), low_bd])
        low_g = np.concatenate([gx for _, gx in ext]) * gain_scale
        # The limit w -> 0 (s = 0, z = 1), approached along the same asymptote six decades below
        # each configuration's data: there the sign of the loop's DC behaviour is decided.
        dc_w = np.array([c.omega_rad_s[0] * DC_FACTOR for c in frf.configs])
        dc_g = np.array([c.response[0] * (1.0 / DC_FACTOR) ** m for c, m in zip(frf.configs, integrators)]) * gain_scale
        dc_bn, dc_bd = structure.bases(dc_w, omega_scale)
        dc_n_row = np.hstack([dc_bn, np.zeros((dc_bn.shape[0], structure.qd + 1))])
        dc_d_row = np.hstack([np.zeros((dc_bd.shape[0], structure.qn + 1)), dc_bd])
        return cls(structure, omega, index, list(frf.names), n_row, d_row, gn_row, omega_scale, gain_scale, low_n_row, low_d_row, low_g,
                   integrators, dc_n_row, dc_d_row, dc_g, line, measured, g * gain_scale, s_point, between)

    def lines_only(self) -> "LoopData":
        """The same data without the points between the lines (itself when it has none)."""
        if self.between == 0:
            return self
        return self.subset(self.line, between=0.0)

    def subset(self, keep: np.ndarray, between: float | None = None) -> "LoopData":
        """The same data at the points ``keep`` (a boolean mask over the points) only: every
        per-point field taken there, the per-configuration ones (extensions, integrators) kept.

        Parameters
        ----------
        keep : ndarray (K,) of bool
            Each configuration's top point must be among them for the roll-off's figures.
        between : float, optional
            The spacing of the points between the lines to record (default: this data's).
        """
        return replace(self, omega_rad_s=self.omega_rad_s[keep], config_index=self.config_index[keep], n_row=self.n_row[keep],
                       d_row=self.d_row[keep], gn_row=self.gn_row[keep], line=self.line[keep], measured=self.measured[keep],
                       g=self.g[keep], s_point=self.s_point[keep], between=self.between if between is None else between,
                       s_weight=None if self.s_weight is None else self.s_weight[keep],
                       s_floor=None if self.s_floor is None else self.s_floor[keep],
                       spec_relax=None if self.spec_relax is None else self.spec_relax[keep])

    @cached_property
    def measured_min_rad_s(self) -> float:
        """The lowest measured frequency (the extension below it excluded)."""
        return float(self.omega_rad_s[self.measured].min())

    @cached_property
    def zero_floor_rad_s(self) -> float:
        """The lowest frequency a controller zero may have: the structure's ``min_zero_rad_s`` when
        given, else ZERO_FLOOR_DECADES below the lowest line when every configuration's loop has an
        integrator (the spec is then held on the extension below the data), else the lowest line."""
        if self.structure.min_zero_rad_s is not None:
            return float(self.structure.min_zero_rad_s)
        typed = all(m + int(self.structure.integrator) > 0 for m in self.integrators)
        return self.measured_min_rad_s * (10.0 ** -ZERO_FLOOR_DECADES if typed else 1.0)

    @cached_property
    def lowest_s_point(self) -> np.ndarray:
        """Index of each configuration's lowest point where |W_S S| <= 1 is held (``s_point``)."""
        k = np.flatnonzero(self.s_point)
        ci = self.config_index[k]
        return k[np.r_[True, ci[1:] != ci[:-1]]]

    def nyquist_loops(self, x: np.ndarray) -> list[np.ndarray]:
        """Per configuration, L on the low-frequency extension then on the data lines, frequency on
        the first axis; x (n,) or (M, n) -> arrays (K_i,) or (K_i, M)."""
        low = (x @ self.low_n_row.T) * self.low_g / (x @ self.low_d_row.T)
        # the lines only: the test is the one fjrtune.solver.analysis runs on the data
        gn, d, bounds = self._nyquist_data
        data = (x @ gn.T) / (x @ d.T)
        out = []
        for i in range(len(self.names)):
            ext = slice(i * LOW_EXTENSION_POINTS, (i + 1) * LOW_EXTENSION_POINTS)
            out.append(np.concatenate([low[..., ext], data[..., bounds[i]:bounds[i + 1]]], axis=-1).T)
        return out

    @cached_property
    def _nyquist_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The G N and D rows of :attr:`_nyquist_rows`' points (taken once: every Nyquist test
        of a descent asks), and the configurations' bounds among them."""
        rows, bounds = self._nyquist_rows
        return self.gn_row[rows], self.d_row[rows], bounds

    @cached_property
    def _nyquist_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The measured lines' points in configuration order, and where each configuration's begin
        and end among them (:meth:`nyquist_loops` evaluates the loop there only)."""
        keep = self.line & self.measured
        rows = np.flatnonzero(keep)
        counts = np.bincount(self.config_index[rows], minlength=len(self.names))
        return rows, np.concatenate([[0], np.cumsum(counts)])

    @property
    def n_params(self) -> int:
        """Length of x."""
        return self.n_row.shape[1]

    def controller(self, x: np.ndarray) -> Controller:
        """The controller of coefficient vector x."""
        qn1 = self.structure.qn + 1
        return self.structure.controller(x[:qn1], x[qn1:], self.omega_scale, self.gain_scale)

    def coefficients(self, controller: Controller) -> np.ndarray:
        """Coefficient vector x of a controller (must fit the structure)."""
        h, t = self.structure.coefficients(controller, self.omega_scale, self.gain_scale)
        return np.concatenate([h, t])

    @cached_property
    def solver_basis(self) -> np.ndarray | None:
        """M with x = M y, the coordinates y in which the synthesis's subproblems are solved (None:
        x itself, as for continuous controllers).

        Discrete: powers of w = (z - 1) / (omega_scale ts) instead of powers of z, for N and for
        D's free part (the delta operator). Across a band far below the Nyquist frequency z^k is
        about 1 for every k, so the rows of the data points in x are nearly parallel in their
        numerator and denominator columns (their condition number ~ (omega_min ts)^-q); in y
        they are as distinct as powers of s / omega_scale are for a continuous controller.
        On the type-0 family of fjrtune.solver.plants (order 3 with the integrator at 1 ms) the
        numerator columns agreed to several digits, and Clarabel failed on the subproblems of
        the best descent (SCS stood in, inaccurately).
        """
        st = self.structure
        if st.ts_s is None:
            return None
        h = self.omega_scale * st.ts_s

        def block(q: int) -> np.ndarray:
            # column j: the z-power coefficients of ((z - 1) / h)^j
            out = np.zeros((q + 1, q + 1))
            for j in range(q + 1):
                out[: j + 1, j] = [math.comb(j, k) * (-1.0) ** (j - k) for k in range(j + 1)]
                out[:, j] /= h**j
            return out

        m = np.zeros((self.n_params, self.n_params))
        qn1 = st.qn + 1
        m[:qn1, :qn1] = block(st.qn)
        m[qn1:, qn1:] = block(st.qd)
        return m

    def root_rows(self, x_start: np.ndarray | None = None, max_pole_rad_s: float | None = None,
                  floor_rad_s: float | None = None) -> np.ndarray:
        """Rows R (ROOT_ROWS, n; discrete with ``x_start``, 2^qn more) with R @ x >= 0 that keep
        the controller's roots where the data can vouch for them.

        Continuous (positive coefficients): every root of N and of D's free part at or above the
        lowest data frequency r (Enestrom-Kakeya: the roots of a positive polynomial
        a_0 + a_1 s + ... have magnitude >= min_k a_k / a_(k+1), so a_k >= r a_(k+1) for every k),
        so that no zero cancels the plant's integrator below the data, complex pairs included; and
        every pole of D below ``max_pole_rad_s`` (default 10 x the top data frequency) by Fujiwara's
        bound |p| <= 2 max_k (a_(q-k) / a_q)^(1/k), so that D keeps its degree and Tustin puts no
        pole near z = -1. Discrete, order 1 or 2: every pole of D's free part inside the radius
        exp(-w_min ts) (the stability triangle of z^2 + a_1 z + a_0 scaled to that radius), so that
        no undamped resonance hides between grid points. Discrete, given ``x_start``: no zero in
        the :meth:`zero_disc` about z = 1 (:meth:`_zero_rows`).

        ``floor_rad_s`` replaces :attr:`zero_floor_rad_s` as the lowest root (continuous).

        A starting point ``x_start`` that violates a low-band or a pole-bound row keeps its own
        level as the bound (so that its roots cannot move further out); one that violates another
        row drops that row, so that it stays admissible.
        """
        st = self.structure
        qn1 = st.qn + 1
        rows = np.zeros((ROOT_ROWS, self.n_params))
        if st.ts_s is None:
            r = (self.zero_floor_rad_s if floor_rad_s is None else floor_rad_s) / self.omega_scale
            pairs = [(k, k + 1) for k in range(st.qn)] + [(qn1 + k, qn1 + k + 1) for k in range(st.qd)]
            row = 0
            for k0, k1 in pairs[: ROOT_ROWS // 2]:  # a_k - r a_(k+1) >= 0
                r_row = r
                if x_start is not None and x_start[k1] > 0:
                    r_row = min(r, x_start[k0] / x_start[k1])
                rows[row, k0], rows[row, k1] = 1.0, -r_row
                row += 1
            omega_max = 10 * float(self.omega_rad_s.max()) if max_pole_rad_s is None else max_pole_rad_s
            c = omega_max / (2 * self.omega_scale)
            for k in range(1, min(st.qd, ROOT_ROWS - row) + 1):  # c^k t_qd - t_(qd-k) >= 0
                ck = c**k
                if x_start is not None and x_start[qn1 + st.qd] > 0 and ck * x_start[qn1 + st.qd] < x_start[qn1 + st.qd - k]:
                    # a start with poles beyond the bound keeps its own level: its poles may not grow
                    ck = x_start[qn1 + st.qd - k] / x_start[qn1 + st.qd] * (1 + 1e-9)
                rows[row, qn1 + st.qd] = ck
                rows[row, qn1 + st.qd - k] = -1.0
                row += 1
        elif st.qd in (1, 2):
            rho = float(np.exp(-self.measured_min_rad_s * st.ts_s))
            if st.qd == 1:  # |t_0| <= rho t_1
                tt = [[-1.0, rho], [1.0, rho]]
            else:  # |t_0| <= rho^2 t_2 and |rho t_1| <= rho^2 t_2 + t_0
                tt = [[-1.0, 0.0, rho**2], [1.0, 0.0, rho**2], [1.0, -rho, rho**2], [1.0, rho, rho**2]]
            rows[: len(tt), qn1:] = tt
        if x_start is not None:
            rows[rows @ x_start < 0] = 0.0
        if st.ts_s is not None and x_start is not None:
            rows = np.vstack([rows, self._zero_rows(x_start)])
        return rows

    def pole_disc(self, x_start: np.ndarray) -> tuple[float, float]:
        """(centre, radius) of the disc in which a discrete controller's free denominator keeps its
        roots (its condition is held on the disc's circle): from z = exp(-w_min ts), so that no
        undamped pole hides between the lowest lines, to z = -exp(-w_top ts), so that a pole
        beyond the data decays at least as fast as the top measured frequency (the data cannot
        vouch for a lightly damped one near z = -1). Enlarged to hold the start's own roots if
        they lie outside it; the unit disc for a start with roots on or outside it. Continuous
        controllers: (0, 1), unused."""
        st = self.structure
        if st.ts_s is None:
            return 0.0, 1.0
        right = float(np.exp(-self.measured_min_rad_s * st.ts_s))
        left = -float(np.exp(-self.omega_rad_s.max() * st.ts_s))
        t = x_start[st.qn + 1:]
        roots = np.roots(np.trim_zeros(t[::-1], "f")) if np.count_nonzero(t) > 1 else np.zeros(0)
        if roots.size and np.max(np.abs(roots)) >= 1.0:
            return 0.0, 1.0
        centre, radius = 0.5 * (right + left), 0.5 * (right - left)
        if roots.size:
            # a start root outside: grow the disc about the same centre, halfway to the unit circle
            need = float(np.max(np.abs(roots - centre)))
            if need >= radius:
                reach = 1.0 - abs(centre)  # the largest disc about the centre inside the unit disc
                radius = min(reach, need + 0.5 * (reach - need)) if need < reach else radius
                if need >= radius:
                    # about the origin, halfway from the start's largest root to the unit circle:
                    # the poles keep a margin from it instead of creeping up to |z| = 1
                    worst = float(np.max(np.abs(roots)))
                    return 0.0, worst + 0.5 * (1.0 - worst)
        return centre, radius

    def pole_angle(self, x_start: np.ndarray) -> float:
        """Angle (rad, from the positive real axis) of the ray s = u e^(j angle), u >= 0, on which a
        continuous controller's denominator condition is held: its poles then stay left of the
        ray and its mirror image, with damping ratio >= sin(angle - pi/2). MIN_POLE_DAMPING, or
        half the start's own smallest damping if it is not more (pi/2, the imaginary axis, for a
        start with a pole on or right of it)."""
        t = x_start[self.structure.qn + 1:]
        roots = np.roots(np.trim_zeros(t[::-1], "f")) if np.count_nonzero(t) > 1 else np.zeros(0)
        zeta = MIN_POLE_DAMPING
        if roots.size:
            worst = float(np.min(-roots.real / np.maximum(np.abs(roots), 1e-300)))
            if worst <= 0.0:
                return 0.5 * np.pi
            # at the bound too (within rounding, as a start clamped to it is): a ray through the
            # start's own poles makes D_c = 0 on it, and no step could pass the exact check
            zeta = 0.5 * worst if worst <= zeta * (1 + 1e-6) else zeta
        return 0.5 * np.pi + float(np.arcsin(zeta))

    def reference_denominator(self, x_c: np.ndarray, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi) -> np.ndarray:
        """The free denominator A (coefficients, lowest power first) that the stability rows hold
        Re(conj(A) D) > 0 against: D_c's own, except that its roots within BOUNDARY_GAP of the
        boundary (inside it) are moved that far in. With a root of D_c on the boundary,
        Re(conj(D_c) D) vanishes there for every D, and holding it positive pins the root where
        it is (seen: a pole pair on the damping ray whose descent stopped, every step rejected);
        against A it is a half-space, and the root can slide along the boundary or move in.
        Discrete: the circle of ``disc``, the gap a fraction of its radius; continuous: the ray
        of ``angle``, the gap in damping ratio."""
        t = np.asarray(x_c[self.structure.qn + 1:], dtype=float)
        tt, roots = self._free_roots(x_c)
        if roots.size == 0:
            return t
        if self.structure.ts_s is not None:
            rel = np.abs(roots - disc[0]) / disc[1]
            near = (rel > 1 - BOUNDARY_GAP) & (rel <= 1 + 10 * REGION_TOL)
            moved = np.where(near, disc[0] + (roots - disc[0]) * (1 - BOUNDARY_GAP) / np.maximum(rel, 1e-300), roots)
        else:
            floor = _ray_damping(angle)
            mag = np.abs(roots)
            damping = -roots.real / np.maximum(mag, 1e-300)
            near = (mag > 0) & (damping >= floor - 10 * REGION_TOL) & (damping < floor + BOUNDARY_GAP)
            target = min(floor + BOUNDARY_GAP, 1.0)
            turned = mag * (-target + 1j * np.sign(roots.imag) * np.sqrt(1 - target**2))
            moved = np.where(near, turned, roots)
        if not np.any(near):
            return t
        a = np.real(np.poly(moved))[::-1] * tt[-1]
        return np.r_[a, np.zeros(t.size - a.size)]

    def boundary_points_at_roots(self, x_c: np.ndarray, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi) -> np.ndarray:
        """qd points of the boundary, the nearest to each root of x_c's free denominator (upper
        half; the boundary's first grid point for missing roots). A root near the boundary could
        otherwise cross it between two grid points, and the exact check then stops the step where
        the root touches it. (Only for the roots within BOUNDARY_GAP, the others' rows replaced
        by duplicates, this reached less on two of three random families tried.)"""
        st = self.structure
        start = disc[0] + disc[1] if st.ts_s is not None else 0.0
        roots = self._free_roots(x_c)[1]
        if st.ts_s is not None:
            b = disc[0] + disc[1] * np.exp(1j * np.abs(np.angle(roots - disc[0])))
        else:
            b = np.abs(roots) * np.exp(1j * angle)
        return np.r_[b, np.full(st.qd - b.size, start)]

    def _in_region(self, roots: np.ndarray, disc: tuple[float, float], angle: float) -> np.ndarray:
        """Which of a free denominator's ``roots`` lie in the region its condition holds them in:
        the closed disc ``disc`` (discrete), left of the ray of ``angle`` and its mirror image
        (continuous), both to REGION_TOL."""
        if self.structure.ts_s is not None:
            return _inside_disc(roots, disc)
        mag = np.abs(roots)
        floor = _ray_damping(angle)
        return (mag > 0) & (-roots.real > (floor - REGION_TOL) * mag) & (roots.real < 0)

    def _count_in_region(self, roots: np.ndarray, disc: tuple[float, float], angle: float) -> int:
        """How many of ``roots`` lie in the region (:meth:`_in_region`)."""
        return int(np.count_nonzero(self._in_region(roots, disc, angle)))

    def escape_points(self, x: np.ndarray, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi) -> np.ndarray:
        """The boundary points nearest the roots of x's free denominator that lie outside the
        region (as :meth:`boundary_points_at_roots` maps roots; empty when none do): where a
        step's denominator left the region, for the rows of :meth:`denominator_rows`."""
        roots = self._free_roots(x)[1]
        out = roots[~self._in_region(roots, disc, angle)]
        if self.structure.ts_s is not None:
            return disc[0] + disc[1] * np.exp(1j * np.abs(np.angle(out - disc[0])))
        return np.abs(out) * np.exp(1j * angle)

    def denominator_rows(self, x_c: np.ndarray, points: np.ndarray, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi) -> np.ndarray:
        """Rows Re(conj(A) D) / |A|^2 at the boundary ``points`` (k,) -> (k, n), A the
        :meth:`reference_denominator` at x_c (the free denominator's rows of
        :meth:`stability_rows`)."""
        return self._denominator_rows_at(x_c, self._powers(points), disc, angle)

    def _powers(self, points: np.ndarray) -> np.ndarray:
        """Powers b^k (points, qd + 1) of the free denominator's basis at boundary ``points``."""
        return np.asarray(points)[:, None] ** np.arange(self.structure.qd + 1)[None, :]

    def _denominator_rows_at(self, x_c: np.ndarray, powers: np.ndarray, disc: tuple[float, float], angle: float) -> np.ndarray:
        """:meth:`denominator_rows` at the points whose :meth:`_powers` are ``powers``."""
        a = powers @ self.reference_denominator(x_c, disc, angle)
        rows = np.zeros((powers.shape[0], self.n_params))
        rows[:, self.structure.qn + 1:] = (np.conj(a)[:, None] * powers).real / (np.abs(a) ** 2)[:, None]
        return rows

    def _free_roots(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x's free denominator with trailing zero coefficients dropped (lowest power first), and
        its roots (none below degree 1). The last few are kept: a descent asks for the current
        iterate's many times (every exact check of a step, every bisection step of its length)."""
        free = np.asarray(x[self.structure.qn + 1:], dtype=float)
        key = free.tobytes()
        cache = self._roots_cache
        hit = cache.get(key)  # read once: a search in another thread may share this loop (kept_loops)
        if hit is not None:
            return hit
        nz = np.flatnonzero(free)
        t = free[:nz[-1] + 1] if nz.size else free[:0]
        out = t, (_roots(t) if t.size > 1 else np.zeros(0, dtype=complex))
        if len(cache) >= 8:
            try:
                cache.pop(next(iter(cache)), None)
            except (RuntimeError, StopIteration):  # another thread changed it meanwhile: it keeps its size
                pass
        cache[key] = out
        return out

    def boundary_grid(self, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi, points: int = BOUNDARY_POINTS) -> np.ndarray:
        """The boundary grid b (points,): b = u exp(j angle) with u = w / omega_scale from w = 0
        to three decades beyond the data each way (the imaginary axis for angle = pi / 2), or
        b = centre + radius exp(j theta) on the upper half of the ``disc``'s circle, both ends
        included."""
        if self.structure.ts_s is None:
            lo = np.log10(self.measured_min_rad_s / self.omega_scale) - 3
            hi = np.log10(self.omega_rad_s.max() / self.omega_scale) + 3
            return np.exp(1j * angle) * np.r_[0.0, np.logspace(lo, hi, points - 1)]
        return disc[0] + disc[1] * np.exp(1j * np.linspace(0.0, np.pi, points))

    def boundary_basis(self, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi, points: int = BOUNDARY_POINTS) -> np.ndarray:
        """Powers b^k (points, qd + 1) of the free denominator's basis on the
        :meth:`boundary_grid`."""
        return self.boundary_grid(disc, angle, points)[:, None] ** np.arange(self.structure.qd + 1)[None, :]

    def stability_rows(self, x_c: np.ndarray, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi) -> tuple[np.ndarray, np.ndarray]:
        """Linear rows R with R @ x > 0 that keep every iterate's closed loops stable (docs/method.md,
        "Stability"), each normalized so that R @ x_c = 1 (but see A below).

        - Re(conj(A) D) / |A|^2 on the boundary grid and at the boundary points nearest D_c's
          roots (:meth:`boundary_points_at_roots`), for the free denominator (fixed factor left
          out), and, continuous, its leading term t_qd / t_c,qd for w -> infinity: with A stable,
          D / A cannot wind around 0, so D stays stable with the same degree. A is D_c with its
          roots near the boundary moved in (:meth:`reference_denominator`; D_c itself when none
          is near), and its rows are below 1 at x_c there. Discrete, on the circle of ``disc``
          (:meth:`pole_disc`): the roots stay inside it.
        - Re(conj(P_c) P) / |P_c|^2 on the Nyquist test's low-frequency extension below the data
          and at w -> 0 (at the data points the S-cone implies it): P / P_c does not wind there
          either, and the loop's DC sign cannot flip (a controller zero crossing z = 1 or s = 0).

        Returns
        -------
        rows : ndarray (BOUNDARY_POINTS + qd (+ 1 continuous) + extension + configurations, n)
            Every row, for the exact check of a step.
        base : ndarray of bool
            The rows always in the subproblem: all but the extension's points between every
            LOW_STRIDE-th (the others enter by constraint generation).
        """
        return self.with_extension_rows(self.free_denominator_rows(x_c, disc, angle), x_c)

    def free_denominator_rows(self, x_c: np.ndarray, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi) -> np.ndarray:
        """The free denominator's rows of :meth:`stability_rows` (the boundary grid, the points
        nearest D_c's roots and, continuous, the leading term)."""
        key = ("boundary", disc, angle)
        grid = self._spec_cache.get(key)  # the grid's powers: the same for every iterate with this region
        if grid is None:
            grid = self._spec_cache[key] = self._powers(self.boundary_grid(disc, angle))
        powers = np.vstack([grid, self._powers(self.boundary_points_at_roots(x_c, disc, angle))])
        rows_d = self._denominator_rows_at(x_c, powers, disc, angle)
        if self.structure.ts_s is None:  # w -> infinity: the leading coefficient keeps its sign
            lead = np.zeros((1, self.n_params))
            lead[0, -1] = 1.0 / x_c[-1] if x_c[-1] != 0.0 else 0.0
            rows_d = np.vstack([rows_d, lead])
        return rows_d

    def with_extension_rows(self, rows_d: np.ndarray, x_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``rows_d`` with the Re(conj(P_c) P) rows of the extension below the data and w -> 0
        after them, and the mask of :meth:`stability_rows`."""
        p_row = self.extension_p_rows
        p_c = p_row @ x_c
        rows_p = (np.conj(p_c)[:, None] * p_row).real / (np.abs(p_c) ** 2)[:, None]
        n_ext = self.low_d_row.shape[0]
        base = np.ones(rows_d.shape[0] + rows_p.shape[0], dtype=bool)
        base[rows_d.shape[0]:][:n_ext] = np.arange(n_ext) % LOW_STRIDE == 0
        return np.vstack([rows_d, rows_p]), base

    def zero_disc(self) -> tuple[float, float] | None:
        """(centre, radius) of the disc about z = 1 in which a discrete controller may have no zero:
        a zero below the lowest line (radius 1 - exp(-w_min ts)) would cancel the plant's low-
        frequency behaviour where the data cannot vouch for it. None for continuous controllers
        (their root rows bound the zeros)."""
        st = self.structure
        if st.ts_s is None:
            return None
        return 1.0, 1.0 - float(np.exp(-self.zero_floor_rad_s * st.ts_s))

    def _zero_rows(self, x_start: np.ndarray) -> np.ndarray:
        """Rows R (2^qn, n) with R @ x >= 0 that keep a discrete controller's zeros out of the
        :meth:`zero_disc`: in w = z - 1, N = c_0 + c_1 w + ... + c_qn w^qn has no root in |w| <= r
        when |c_0| > sum_j |c_j| r^j (then |N| >= |c_0| - sum_j |c_j| r^j > 0 there), one row
        sign(c_0) c_0 - sum_j s_j c_j r^j >= 0 per sign pattern s. A convex condition, not a
        linearization: near z = 1 the one taken at N_c, Re(conj(N_c) N) / |N_c|^2 on the circle,
        has rows of norm ~1 / |N_c|, which grow without bound as a zero nears the circle (the
        interior-point solver then fails; see fjrtune.solver.synthesis). Exact for one zero near
        z = 1 and the others far from it, which is the case it is for (a PI zero held down at the
        lowest line). A start outside it keeps its own level (r shrunk until it holds), so that
        its zeros cannot move further in; rows of a start with N(1) = 0 are dropped."""
        st = self.structure
        disc = self.zero_disc()
        qn1 = st.qn + 1
        # c = B h for the numerator h (powers of z): z^k = (1 + w)^k = sum_j binom(k, j) w^j
        k = np.arange(qn1)
        binom = np.array([[math.comb(int(kk), int(j)) for kk in k] for j in k], dtype=float)
        c0 = float(binom[0] @ x_start[:qn1])
        signs = np.array(list(itertools.product((-1.0, 1.0), repeat=st.qn))).reshape(2**st.qn, st.qn)
        rows = np.zeros((signs.shape[0], self.n_params))
        if c0 == 0.0:
            return rows
        r = disc[1]
        c = binom @ x_start[:qn1]
        spread = float(np.sum(np.abs(c[1:]) * r ** k[1:]))
        if spread >= abs(c0):  # the start is outside: its own level (each r^j shrinks at least as much)
            r = r * abs(c0) / spread * (1 - 1e-9)
        weights = np.c_[np.ones(signs.shape[0]), -signs * r ** k[1:]]
        rows[:, :qn1] = np.sign(c0) * (weights @ binom)
        return rows

    def denominator_stays_stable(self, x_c: np.ndarray, x: np.ndarray, disc: tuple[float, float] = (0.0, 1.0), angle: float = 0.5 * np.pi) -> bool:
        """Exact check that x's free denominator has as many roots in the region of its condition
        (the disc ``disc``, or left of the ray of ``angle``) as x_c's, with the same degree and the sign of its leading
        coefficient (so no root escapes through infinity), counted from the roots themselves.
        (Re(conj(D_c) D) > 0 on the boundary implies it, but says nothing where D_c has a root on
        the boundary: a pole held at the edge of a disc at -0.53349 stepped to -0.53358, then on
        to -0.99937. The zeros are held by :meth:`root_rows`, exactly.)"""
        tc, roots_c = self._free_roots(x_c)
        t, roots = self._free_roots(x)
        if t.size != tc.size or t.size == 0 or np.sign(t[-1]) != np.sign(tc[-1]):
            return False
        return self._count_in_region(roots, disc, angle) == self._count_in_region(roots_c, disc, angle)

    def values(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """N, D and G N at every point, for x of shape (n,) -> (K,), or (M, n) -> (M, K)."""
        return x @ self.n_row.T, x @ self.d_row.T, x @ self.gn_row.T

    def activities(self, x: np.ndarray, spec: Spec) -> dict[str, np.ndarray]:
        """Each constraint's left side over right side at x (<= 1 where it holds), at every point;
        x of shape (n,) gives arrays (K,), x of shape (M, n) arrays (M, K).

        ``S`` is returned for zeta = 1 rad/s: |D| / (w |P|) at the ``s_point`` (the lines and, for a
        loop with an integrator, the extension below them), zero between the lines (zeta is the
        data's figure, as the paper defines it); zeta(x) = 1 / max of it. ``GS`` (a spec with a
        stiffness K): K |G S| = K |G| |D| / |P|. ``rolloff`` is zero but at each configuration's
        top frequency (a line).
        """
        n, d, gn = self.values(x)
        terms, abs_d, abs_p = spec_check.activities_and_moduli(spec, self.omega_rad_s, d, gn, n, self.g, self.gain_scale, abs_w_t=self.abs_w_t(spec))
        # S in the order the synthesis has always walked the terms in
        act = {"margin": terms.pop("margin"), "T": terms.pop("T"),
               "S": np.where(self.s_point, abs_d / (self.omega_rad_s * abs_p), 0.0), **terms}
        if self.s_weight is not None:
            act["S"] = act["S"] * self.s_weight
        top = np.zeros_like(abs_d)
        k = self.top_index
        top[..., k] = np.abs(gn[..., k]) / (TOP_LOOP_GAIN * abs_d[..., k])
        act["rolloff"] = top
        if self.spec_relax is not None:
            for name in act:
                if name != "S":
                    act[name] = act[name] / self.spec_relax
        return act

    def zeta(self, x: np.ndarray) -> float:
        """The largest zeta with |zeta/(j w) S| <= 1 at every ``s_point``: min w |P| / |D|."""
        _, d, gn = self.values(x)
        w = self.omega_rad_s[self.s_point]
        if self.s_weight is not None:
            w = w / self.s_weight[self.s_point]
        return spec_check.zeta_rad_s(w, d[..., self.s_point], gn[..., self.s_point])


# The descents' points of the last data searched, by data object, structure and points between the
# lines: they depend on these alone, and the dashboard's slider steps search the same data again and
# again (7 ms to build on a bundled joint's effective plant, on the first answer's path).
_LOOPS_KEPT = 8
_loops_made: OrderedDict[tuple, tuple[weakref.ref, tuple[LoopData, LoopData]]] = OrderedDict()
_loops_lock = threading.Lock()
# A kept LoopData's per-spec rows (LoopData._spec_cache) are dropped past this many: one set per
# spec a search asked for
_SPEC_ROWS_KEPT = 48


def kept_loops(frf: FRFData, structure: Structure, between: float = BETWEEN_LOG_SPACING) -> tuple[LoopData, LoopData]:
    """``LoopData.build(frf, structure, between=between)`` and its lines alone (where starts are
    made), made once for the same data object: the last :data:`_LOOPS_KEPT` are kept, and a new
    object, even with the same values, gets its own.

    Parameters
    ----------
    frf : FRFData
    structure : Structure
    between : float
        The points between the lines (:meth:`LoopData.build`).

    Returns
    -------
    tuple of LoopData
        (every point, the lines alone); shared by every caller that asks for the same data object
        (their per-spec rows too, dropped past :data:`_SPEC_ROWS_KEPT` sets).
    """
    key = (id(frf), structure, between)
    with _loops_lock:
        hit = _loops_made.get(key)
        if hit is not None and hit[0]() is frf:
            _loops_made.move_to_end(key)
            for loop in hit[1]:
                if len(loop._spec_cache) > _SPEC_ROWS_KEPT:
                    loop._spec_cache.clear()
            return hit[1]
    full = LoopData.build(frf, structure, between=between)
    made = (full, full.lines_only())
    with _loops_lock:
        _loops_made[key] = (weakref.ref(frf), made)
        _loops_made.move_to_end(key)
        while len(_loops_made) > _LOOPS_KEPT:
            _loops_made.popitem(last=False)
    return made


def _roots(t: np.ndarray) -> np.ndarray:
    """np.roots of the polynomial with coefficients ``t`` (lowest power first, the last nonzero),
    without np.roots' checks and copies: the same companion matrix's eigenvalues (a descent asks
    for its iterates' free denominators' roots a few hundred times a search)."""
    p = t[::-1]
    nz = np.flatnonzero(p)
    zeros = p.size - 1 - nz[-1]  # zero roots (np.roots appends them)
    p = p[:nz[-1] + 1]
    if p.size < 2:
        return np.zeros(zeros)
    a = np.zeros((p.size - 1, p.size - 1))
    a[0, :] = -p[1:] / p[0]
    k = np.arange(p.size - 2)
    a[k + 1, k] = 1.0
    r = np.linalg.eigvals(a)
    return np.concatenate([r, np.zeros(zeros, r.dtype)]) if zeros else r


def _ray_damping(angle: float) -> float:
    """The damping ratio of the ray s = u exp(j angle), u >= 0."""
    return float(np.sin(angle - 0.5 * np.pi))


def _inside_disc(roots: np.ndarray, disc: tuple[float, float]) -> np.ndarray:
    """Which of ``roots`` lie in the closed disc, to REGION_TOL of its radius."""
    # the tolerance only where it cannot reach the unit circle (the unit disc itself is used for
    # a start with roots on or outside it)
    tol = REGION_TOL if abs(disc[0]) + disc[1] * (1 + REGION_TOL) < 1.0 else 1e-9
    return np.abs(roots - disc[0]) <= disc[1] * (1 + tol)


