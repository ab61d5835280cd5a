"""The paper's convex-concave formulation, written straightforwardly, for comparison only.

Every iteration rebuilds one cvxpy problem over every data point with the paper's substitutions
(its eqs. 18-34): Phi = 2 Re(conj(P_c) P) - |P_c|^2 <= |P|^2, each bound |X| <= |P| as
|X|^2 <= Phi, and zeta through gamma: |D|^2 <= w^2 gamma Phi with zeta^2 <= 2 zeta_c^2 - gamma zeta_c^4
(which caps zeta at sqrt(2) zeta_c per iteration). It holds the same side constraints as fjrtune's
synthesis, so that both solve one problem: |L| <= TOP_LOOP_GAIN at each configuration's top
frequency, the root placement rows of :meth:`LoopData.root_rows`, Re(conj(P_c) P) > 0 on the
Nyquist test's extension below the data (so that the loop cannot lose stability there), positive
coefficients for a continuous start with positive coefficients, and the denominator condition of
docs/method.md ("Stable at every iterate"), Re(conj(D_c) D) > 0 on a dense grid of a boundary,
ends included, the boundary fjrtune holds it on: the circle of :meth:`LoopData.pole_disc`
(discrete), the ray of :meth:`LoopData.pole_angle` (continuous), so that the controller's poles
stay in the same region as fjrtune's; as the grid alone lets a root cross between two of its
points, each step is also checked on the roots (:meth:`LoopData.denominator_stays_stable`).

It works in s and in z, with and without the integrator, for any order. Its result says whether the
final controller stabilizes every configuration and meets the spec on the data
(:func:`fjrtune.solver.analysis.analyze`): only such a result is a valid reference.
:func:`fjrtune.solver.synthesis.synthesize` is the method fjrtune uses; this module exists so that
benchmarks and tests can compare against it. Frequencies in rad/s.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Iterator

import cvxpy as cp
import numpy as np

from . import _spec_check as spec_check
from .analysis import analyze
from .controller import Controller, Structure
from .frf import FRFData
from .initial import find_initial
from ._loop_data import TOP_LOOP_GAIN, LoopData
from .specs import Spec
from ._threads import single_blas_thread

# Points of the stability boundary on which Re(conj(D_c) D) / |D_c|^2 >= STABILITY_MARGIN is held,
# as Re(conj(P_c) P) / |P_c|^2 below the data (the values are 1 at x = x_c).
BOUNDARY_POINTS = 256
STABILITY_MARGIN = 1e-3


@dataclass(frozen=True)
class ReferenceIteration:
    """One iteration of the reference: zeta after it, wall time, solver status."""

    iteration: int
    zeta_rad_s: float
    seconds: float
    status: str


@dataclass(frozen=True)
class ReferenceResult:
    """Outcome of :func:`synthesize_reference`.

    Attributes
    ----------
    controller : Controller
        The last iterate (the start if no iteration improved on it).
    zeta_rad_s : float
        min w |1 + L| over the data for ``controller``.
    history : list of ReferenceIteration
        Iteration 0 is the start.
    stable : bool
        Every configuration's closed loop is stable by the Nyquist criterion on the data.
    meets_spec : bool
        The margin circle, |W_T T| <= 1 and |W_U U| <= 1 hold on every data point (relative
        tolerance spec_check.SPEC_TOL).
    violations : list of str
        What fails, in words.
    seconds : float
    """

    controller: Controller
    zeta_rad_s: float
    history: list[ReferenceIteration]
    stable: bool
    meets_spec: bool
    violations: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def valid(self) -> bool:
        """Stable and within the spec on the data: only then does the result count."""
        return self.stable and self.meets_spec

    def __iter__(self) -> Iterator:
        """``controller, zeta, history = synthesize_reference(...)`` as before this class existed."""
        return iter((self.controller, self.zeta_rad_s, self.history))


def data_violations(controller: Controller, frf: FRFData, spec: Spec) -> tuple[list[str], list[str]]:
    """Stability (Nyquist on the data) and spec violations on the data, in words.

    Returns
    -------
    unstable : list of str
        One entry per configuration whose closed loop the Nyquist criterion rejects.
    spec : list of str
        One entry per configuration and violated bound.
    """
    unstable, out = [], []
    for a in analyze(controller, frf, spec):
        if not a.stable:
            unstable.append(f"configuration '{a.name}': closed loop unstable by the Nyquist criterion on the data")
        act = {k: v for k, v in a.activities(spec).items() if k != "GS"}  # no stiffness in this formulation
        for name, k in spec_check.violated(act).items():
            out.append(f"configuration '{a.name}': {spec_check.TERM_NAMES[name]} at {a.freq_hz[k]:.4g} Hz is {100 * act[name][k]:.2f}% of its bound")
    return unstable, out


def _meets_on_data(loop: LoopData, spec: Spec, x: np.ndarray, frf: FRFData) -> bool:
    """x meets the spec (margin, T, U, roll-off; relative tolerance spec_check.SPEC_TOL) on every data point
    and stabilizes every configuration (Nyquist test on the data)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        act = loop.activities(x, spec)
    act.pop("S")
    if not spec_check.meets(act):
        return False
    unstable, _ = data_violations(loop.controller(x), frf, spec)
    return not unstable


def _squared_le(vec_re, vec_im, phi):
    """|v|^2 <= phi per point, as second-order cones: |[2 v, 1 - phi]| <= 1 + phi."""
    return cp.SOC(1 + phi, cp.vstack([2 * vec_re, 2 * vec_im, 1 - phi]), axis=0)


# Solvers tried in turn on each iteration's problem (the solver is not part of the formulation;
# SCS was tried too: slower by 10-50x here and its inaccurate optima fail the acceptance check).
_ATTEMPTS = (
    ("CLARABEL", {}),
    ("CLARABEL", {"tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7, "tol_feas": 1e-7, "max_iter": 400}),
)


def _solve(prob: cp.Problem) -> tuple[bool, str]:
    """Solve with the first of _ATTEMPTS that reaches an optimum: whether one did, and cvxpy's
    status in words (with the settings when not Clarabel's defaults), or the last failure."""
    last = "solver_error"
    for k, (solver, options) in enumerate(_ATTEMPTS):
        if solver not in cp.installed_solvers():
            continue
        try:
            with warnings.catch_warnings():
                # "Solution may be inaccurate": the status says so, and the result is judged on the data.
                warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
                prob.solve(solver=solver, **options)
        except cp.error.SolverError as exc:
            last = f"solver_error ({solver}: {str(exc).splitlines()[0][:60]})"
            continue
        tag = "" if k == 0 else " (looser tolerances)"
        if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
            return True, f"{prob.status}{tag}"
        last = f"{prob.status}{tag}"
    return False, last


@dataclass(frozen=True)
class _Fixed:
    """What every iteration's problem shares: the points, |W_T|, the start's sign pattern and
    boundary (the poles' region), the root rows and the rows of P, X, P below the data and D on
    the boundary."""

    w: np.ndarray
    w_t: np.ndarray
    positive: bool
    roots: np.ndarray
    qn1: int
    discrete: bool
    x_start: np.ndarray
    disc: tuple
    angle: float
    powers: np.ndarray
    p_row: np.ndarray
    x_row: np.ndarray
    p_low: np.ndarray
    top: np.ndarray

    @classmethod
    def of(cls, loop: LoopData, spec: Spec, x_c: np.ndarray, max_pole_rad_s: float | None) -> "_Fixed":
        """The rows of ``loop`` for the start ``x_c``."""
        structure = loop.structure
        w = loop.omega_rad_s
        w_t = np.abs(spec.w_t(w))
        positive = structure.ts_s is None and bool(np.all(x_c >= 0))
        roots = loop.root_rows(x_c, max_pole_rad_s)
        qn1 = structure.qn + 1
        # The free denominator's condition on the boundary fjrtune's synthesis holds it on, at every
        # order: a discrete controller's on the circle of LoopData.pole_disc (poles away from z = -1,
        # where the data cannot vouch for them), a continuous one's on the ray of LoopData.pole_angle
        # (poles with at least its damping). On the unit circle or the imaginary axis instead, the
        # reference reached a higher zeta than fjrtune only with a pole the data cannot vouch for
        # (next to z = -1, or a nearly undamped pair).
        discrete = structure.ts_s is not None
        x_start, disc, angle = x_c, loop.pole_disc(x_c), loop.pole_angle(x_c)
        powers = loop.boundary_basis(disc, angle, BOUNDARY_POINTS)
        p_row = loop.d_row + loop.gn_row
        x_row = loop.gn_row + spec.sigma * loop.d_row
        p_low = loop.low_d_row + loop.low_g[:, None] * loop.low_n_row
        top = loop.top_index
        return cls(w, w_t, positive, roots, qn1, discrete, x_start, disc, angle, powers, p_row, x_row, p_low, top)


def _problem(loop: LoopData, spec: Spec, f: _Fixed, x_c: np.ndarray, zeta_c: float) -> tuple[cp.Problem, cp.Variable, np.ndarray]:
    """One iteration's problem around ``x_c``: the problem, its variable y and the scale of x = scale * y."""
    w, w_t, positive, roots, qn1, discrete, powers = f.w, f.w_t, f.positive, f.roots, f.qn1, f.discrete, f.powers
    p_row, x_row, p_low, top = f.p_row, f.x_row, f.p_low, f.top
    # x = scale * y: the numerator's coefficients brought to the size of the denominator's (a
    # change of variables, the same problem; a low-gain start has |h| ~ 1e-5 |t|)
    scale = np.ones(loop.n_params)
    h_norm, t_norm = np.linalg.norm(x_c[:qn1]), np.linalg.norm(x_c[qn1:])
    if h_norm > 0 and t_norm > 0:
        scale[:qn1] = h_norm / t_norm
    y = cp.Variable(loop.n_params)
    x = cp.multiply(scale, y)
    # zeta and gamma in units of zeta_c and 1 / zeta_c^2 (the same problem, scaled for the solver)
    zeta = cp.Variable()
    gamma = cp.Variable(nonneg=True)
    p_c = p_row @ x_c
    xm_c = x_row @ x_c
    pl_c = p_low @ x_c
    rows_low = (np.conj(pl_c)[:, None] * p_low).real / (np.abs(pl_c) ** 2)[:, None]
    # Each point's constraints divided by |P_c|^2 (or |X_c|^2): the same set, better scaled.
    sp = 1.0 / np.abs(p_c)
    sx = 1.0 / np.abs(xm_c)
    phi = 2 * ((np.conj(p_c) * sp**2)[:, None] * p_row).real @ x - 1.0
    phi_x = 2 * ((np.conj(xm_c) * sx**2)[:, None] * x_row).real @ x - 1.0
    # |D|^2 <= w^2 gamma Phi divided by w^2 (per point, the same set): D scaled by zeta_c / w
    d_p = loop.d_row * (sp * zeta_c / w)[:, None]
    d_x = spec.r_m * loop.d_row * sx[:, None]
    t_rows = (w_t * sp)[:, None] * loop.gn_row
    cons = [
        _squared_le(d_x.real @ x, d_x.imag @ x, phi_x),
        _squared_le(t_rows.real @ x, t_rows.imag @ x, phi),
        # |D|^2 <= w^2 gamma Phi: rotated cone |[2 D, gamma - Phi]| <= gamma + Phi (D scaled by zeta_c / w)
        cp.SOC(gamma + phi, cp.vstack([2 * d_p.real @ x, 2 * d_p.imag @ x, gamma - phi]), axis=0),
        # zeta^2 <= 2 zeta_c^2 - gamma zeta_c^4, i.e. (scaled) zeta^2 <= 2 - gamma
        cp.SOC(3 - gamma, cp.hstack([2 * zeta, -1 + gamma])),
        roots @ x >= 0,
    ]
    # fjrtune's roll-off at each configuration's top frequency, in the paper's style:
    # |G N / l|^2 <= 2 Re(conj(D_c) D) - |D_c|^2 (scaled by |D_c|^2)
    d_c = loop.d_row[top] @ x_c
    sd = 1.0 / np.abs(d_c)
    phi_d = 2 * ((np.conj(d_c) * sd**2)[:, None] * loop.d_row[top]).real @ x - 1.0
    g_top = (sd / TOP_LOOP_GAIN)[:, None] * loop.gn_row[top]
    cons.append(_squared_le(g_top.real @ x, g_top.imag @ x, phi_d))
    if spec.alpha > 0:
        u = (spec.alpha * loop.gain_scale * sp)[:, None] * loop.n_row
        cons.append(_squared_le(u.real @ x, u.imag @ x, phi))
    if positive:
        cons.append(x >= 0)
    # Re(conj(P_c) P) > 0 on the Nyquist test's extension below the data (at the data points the
    # S cone implies it), scaled by |P_c|^2: P / P_c cannot wind there, so the loop stays stable.
    cons.append(rows_low @ x >= STABILITY_MARGIN)
    # Re(conj(D_c) D) > 0 on the boundary (free denominator), scaled by |D_c|^2: D stays stable.
    df_c = powers @ x_c[qn1:]
    away = np.abs(df_c) > 1e-12 * np.max(np.abs(df_c))  # a start with a root on the boundary
    rows_b = (np.conj(df_c[away])[:, None] * powers[away]).real / (np.abs(df_c[away]) ** 2)[:, None]
    # >= STABILITY_MARGIN, not >= 0 (1 at D = D_c): a root of D may not land on the boundary.
    cons.append(rows_b @ x[qn1:] >= STABILITY_MARGIN)
    if not discrete and x_c[-1] != 0.0:  # and the leading coefficient keeps its sign (w -> infinity)
        cons.append(x[-1] / x_c[-1] >= STABILITY_MARGIN)
    prob = cp.Problem(cp.Maximize(zeta), cons)
    return prob, y, scale


@single_blas_thread
def synthesize_reference(
    frf: FRFData,
    spec: Spec,
    structure: Structure = Structure(),
    initial: Controller | None = None,
    *,
    max_iterations: int = 60,
    rel_tol: float = 1e-3,
    max_pole_rad_s: float | None = None,
) -> ReferenceResult:
    """The paper's iteration on every point, rebuilt and solved each iteration.

    Parameters
    ----------
    frf : FRFData
    spec : Spec
    structure : Structure
        Continuous or discrete, with or without the integrator, any order.
    initial : Controller, optional
        The start (must stabilize every configuration and meet the spec on the data); default
        the automatic start of :func:`fjrtune.solver.initial.find_initial`.
    max_iterations : int
    rel_tol : float
        Stop when an iteration raises zeta by less than this fraction.
    max_pole_rad_s : float, optional
        Bound on a continuous controller's poles, as in :func:`fjrtune.solver.synthesis.synthesize`
        (:func:`fjrtune.solver.design.design` passes half the drive's Nyquist frequency).

    Returns
    -------
    ReferenceResult
    """
    t_start = time.perf_counter()
    loop = LoopData.build(frf, structure)
    if initial is None:
        start = find_initial(loop, spec, max_pole_rad_s=max_pole_rad_s)
        if not start.admissible:
            raise ValueError(f"the automatic start misses the spec ({start.note}); give an initial controller")
        initial = start.controller
    x_c = loop.coefficients(initial)
    x_c = x_c / np.linalg.norm(x_c)
    zeta_c = loop.zeta(x_c)
    history = [ReferenceIteration(0, zeta_c, 0.0, "initial")]
    fixed = _Fixed.of(loop, spec, x_c, max_pole_rad_s)
    for it in range(1, max_iterations + 1):
        t0 = time.perf_counter()
        prob, y, scale = _problem(loop, spec, fixed, x_c, zeta_c)
        solved, status = _solve(prob)
        if not solved or y.value is None:
            history.append(ReferenceIteration(it, zeta_c, time.perf_counter() - t0, status))
            break
        x_new = scale * np.asarray(y.value, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            zeta_new = loop.zeta(x_new)
        gain = (zeta_new - zeta_c) / zeta_c if np.isfinite(zeta_new) else 0.0
        # The exact optimum of the inner approximation meets every constraint; an inaccurate one
        # need not, and is taken only if it does (spec on every point, Nyquist test on the data).
        # The boundary rows are held on samples of the boundary, and a root can cross it between
        # two: the poles' region is checked on the roots, as fjrtune's exact check does (without
        # it the reference could end with a nearly undamped pole pair far above the band).
        if gain > 0 and not (_meets_on_data(loop, spec, x_new, frf) and loop.denominator_stays_stable(fixed.x_start, x_new, fixed.disc, fixed.angle)):
            history.append(ReferenceIteration(it, zeta_c, time.perf_counter() - t0,
                                              f"{status}, step misses the spec, stability or the poles' region on the data"))
            break
        if gain > 0:
            x_c, zeta_c = x_new / np.linalg.norm(x_new), zeta_new
        history.append(ReferenceIteration(it, zeta_c, time.perf_counter() - t0, status))
        if gain < rel_tol:
            break
    controller = loop.controller(x_c)
    unstable, spec_violations = data_violations(controller, frf, spec)
    return ReferenceResult(controller, zeta_c, history, not unstable, not spec_violations, unstable + spec_violations, time.perf_counter() - t_start)
