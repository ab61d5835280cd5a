"""Bandwidth-maximizing FRF synthesis over all configurations: a convex-concave iteration.

Every iteration solves one second-order-cone program (fjrtune.solver._ipm's interior-point method, or
Clarabel where the answer must be its: fjrtune.solver._conic.solve; in the standard form written by
fjrtune.solver._conic) in the controller coefficients. Constraints (docs/method.md) at every data point, linearized around the current
controller x_c so that each is an inner approximation:

- margin circle  r_m |D| <= Re(conj(X_c) X) / |X_c|,     X = G N + sigma D
- |W_T T| <= 1   |W_T| |G N| <= Re(conj(P_c) P) / |P_c|,  P = D + G N
- |W_U U| <= 1   alpha |N| <= Re(conj(P_c) P) / |P_c|
- |W_S S| <= 1   zeta |D| / w <= Re(conj(P_c) P) / |P_c|
- |G S| <= 1/K   K |G| |D| <= Re(conj(P_c) P) / |P_c|      (the dynamic stiffness, when K > 0)

The points include the plant's asymptote two decades below each configuration's data and w -> 0
(docs/method.md, "The low end of the data"), so that a loop crossing over below the lowest line
is held to the spec there too; a design the data's low end limits is ``data_limited``.

zeta multiplies |D|, so instead of the paper's gamma substitution (which caps the growth of zeta at
sqrt(2) per iteration) each iteration takes one generalized Dinkelbach step: with zeta fixed at the
current zeta_c it maximizes a uniform relative increase s of the S-constraint,
zeta_c |D| / w + s zeta_c |D_c| / w <= Re(conj(P_c) P) / |P_c|, under the normalization |x| <= 1
(the constraints are homogeneous in x).

Exact on every point by constraint generation: the subproblem is solved on a working set (per
cone kind, the points per configuration nearest to binding); the step is then checked on every
point, and points it violates join the working set and the same linearization is solved
again, until the step holds everywhere. Only if that stops adding points (solver tolerance) is
the step shortened on the convex linearized set, which contains x_c. The points are the data
lines and points between neighbouring lines (at most BETWEEN_LOG_SPACING apart), the plant there
interpolated from the two lines (fjrtune.solver._between), so that the margin circle and the T
and U bounds hold between the lines too; zeta is the lines' figure.

Stable by construction: every subproblem also holds Re(conj(D_c) D) > 0 for the free denominator on
the whole stability boundary (with D_c stable, D cannot gain an unstable root or lose degree) and
Re(conj(P_c) P) > 0 on the low-frequency extension below the data (at the data points the S-cone
implies it; above them the roll-off |L| <= TOP_LOOP_GAIN holds), so the closed loops' Nyquist
windings cannot change between iterates. The extension's points enter the subproblem like the data
points: every LOW_STRIDE-th (fjrtune.solver._loop_data) always, the others when a step takes them
below the margin (constraint generation). Each step is checked exactly: the denominator condition
as a polynomial on the whole boundary (a step whose denominator left its region between the
boundary grid's points gets the rows at the boundary points nearest the escaped roots, and the
subproblem is solved again), the rest on every point. The final Nyquist test on the data
is a final check; if it ever rejects iterates, the result says so (status ``rejected``), never
``converged``.

Also held at every iteration: |L| <= TOP_LOOP_GAIN at each configuration's top frequency, and the
linear root-placement rows of :meth:`LoopData.root_rows`. A start that misses the spec is first
lowered in gain in 3 % steps; if no such gain meets the spec, it is brought inside the spec by the
same steps with a uniform margin s on every spec cone (:func:`_restore_feasibility`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from . import _conic as conic, _spec_check as spec_check
from .analysis import ConfigAnalysis, analyze
from ._between import BETWEEN_LOG_SPACING
from .cancel import CancelToken, raise_if_cancelled
from ._conic import ConeProgram
from .controller import Controller, Structure
from .frf import FRFData
from .initial import InitialError, Start, assess, back_off_gain, find_initial, unstable_config
from ._loop_data import STABILITY_MARGIN, TOP_LOOP_GAIN, LoopData
from .result import Binding, IterationRecord, StartOutcome, Status, SynthesisResult
from .specs import Spec
from ._threads import single_blas_thread

# The subproblem is solved with this much slack in hand, so that solver tolerances (~1e-8)
# never leave the exact check below with a violated point.
_TIGHTEN = 1e-6
# A linear row (root placement, positivity) may be missed by this much, relative to its norm: a
# solver tolerance. From a start on a row's bound (a pole kept at its own level) each step misses
# it by the solver's accuracy, and with a bound of zero every step was cut to nothing. Holding the
# rows with slack in the subproblem instead, as the cones (_TIGHTEN), lost zeta on some of
# benchmarks/bench_ratio.py's families.
_ROW_TOL = 1e-7
# Rounds of constraint generation per linearization before a step is shortened instead.
_ROUNDS = 6
# Boundary points kept for the rows of a free denominator that left its region (the latest).
_MAX_ESCAPE_POINTS = 32
# A point added by constraint generation leaves the working set when its activity falls below this.
_KEEP = 0.9
# The convex restore stops as stalled when a full step lowers the spec activity by less than this.
_RESTORE_PROGRESS = 0.02
# ... or after this many steps: a start that needs more is far from anything the spec allows.
_RESTORE_ITERATIONS = 15
# A start below the spec's stiffness K is brought to it in stages, each asking at most this factor
# more (_raise_stiffness), at most this many stages (1.5^12 ~ 130: from a lead start's stiffness to
# K, with room for stages tried again at a shorter step).
_STIFFNESS_STEP = 1.5
_STIFFNESS_STAGES = 20


class _Working:
    """The working sets' sizes of one descent: points per configuration and cone kind (grows when
    generated points need room), and the stability rows in the subproblem."""

    def __init__(self, loop: LoopData, spec: Spec, per_config: int, linear: np.ndarray, step_cap: float, disc: tuple[float, float], angle: float) -> None:
        self.loop, self.spec, self.linear, self.step_cap, self.disc, self.angle = loop, spec, linear, step_cap, disc, angle
        self.names = ("margin", "T", "S") + (("U",) if spec.alpha > 0 else ()) + (("GS",) if spec.stiffness > 0 else ())
        self.sizes = np.bincount(loop.config_index)
        # each configuration's first point (configurations one after the other: LoopData)
        self.first = np.r_[0, np.cumsum(self.sizes)[:-1]].astype(np.int64)
        self.key_config = loop.config_index * 8.0  # the working set's keys' configuration part (_working_set)
        self.lines = np.flatnonzero(loop.line)
        # pairs of neighbouring lines in different configurations
        self.other_config = loop.config_index[self.lines[1:]] != loop.config_index[self.lines[:-1]]
        # per cone kind: a kind whose generated points need room grows alone
        self.per_config = {name: min(per_config, int(self.sizes.max())) for name in self.names}
        # the stability rows always in the subproblem, and those a step took below the margin
        # (kept for the rest of the descent: few, and a long step finds them again)
        self.stab_base = loop.stability_rows(np.ones(loop.n_params))[1]
        self.stab_forced = np.zeros_like(self.stab_base)
        # boundary points where a step's free denominator left the region (kept, like those rows)
        self.escape = np.zeros(0, dtype=complex)
        # subproblems solved, those Clarabel could not solve, and those of them SCS solved
        self.solves = self.last_resort = self.scs_solved = 0
        # whether the last subproblem's optimum was at the step cap: the next one's likely is too
        # (the first iterations of a descent from afar), and Clarabel decides those (_conic.solve)
        self.capped = False
        # unless any optimal point at the cap will do (_conic.solve's any_point_at_cap)
        self.any_point_at_cap = False

    def stab_set(self) -> np.ndarray:
        """Indices of the stability rows in the subproblem."""
        return np.flatnonzero(self.stab_base | self.stab_forced)

    @property
    def m(self) -> int:
        """The largest cone kind's working-set size (points over all configurations)."""
        return max(int(np.sum(np.minimum(n, self.sizes))) for n in self.per_config.values())

    def fit(self, forced: dict[str, np.ndarray]) -> None:
        """Grow each kind's working sets (in steps of 8 points per configuration) until every
        configuration's generated points of that kind fit."""
        for name, f in forced.items():
            need = int(np.max(np.bincount(self.loop.config_index[f], minlength=self.sizes.size))) if f.any() else 0
            if need > self.per_config[name]:
                self.per_config[name] = min(int(self.sizes.max()), 8 * int(np.ceil((need + 4) / 8)))


def _row_bounds(values_c: np.ndarray) -> np.ndarray:
    """Bounds of stability rows whose values at x_c are ``values_c``: the margin, or half the
    value where that is lower, or the value itself where it is not positive (half of a negative
    value lies above it), so that x_c meets every row."""
    return np.minimum(STABILITY_MARGIN, np.where(values_c > 0, 0.5 * values_c, values_c))


def _linear_rows(loop: LoopData, spec: Spec, x_c: np.ndarray, disc: tuple[float, float], angle: float) -> dict[str, np.ndarray]:
    """Linearization rows at x_c, every point, each row scaled to be O(1) at x_c."""
    p_row = loop.p_row
    x_row = loop.margin_row(spec.sigma)
    p_c = p_row @ x_c
    xm_c = x_row @ x_c
    abs_p = np.abs(p_c)
    abs_x = np.abs(xm_c)
    a_p = (np.conj(p_c)[:, None] * p_row).real / (abs_p**2)[:, None]
    a_x = (np.conj(xm_c)[:, None] * x_row).real / (abs_x**2)[:, None]
    top = loop.top_index
    d_c = loop.d_row[top] @ x_c
    abs_d = np.abs(d_c)
    a_d = (np.conj(d_c)[:, None] * loop.d_row[top]).real / (abs_d**2)[:, None]
    stab, _ = loop.stability_rows(x_c, disc, angle)
    # x_c itself is closer than the margin on a denominator row taken against a root moved in from
    # the boundary (LoopData.reference_denominator); on the region's edge such a row is zero at x_c
    # up to rounding
    stab_lower = _row_bounds(stab @ x_c)
    stab_tol = _ROW_TOL * np.linalg.norm(stab, axis=1)
    return {"a_p": a_p, "a_x": a_x, "abs_p": abs_p, "abs_x": abs_x, "a_d": a_d, "abs_d": abs_d, "stab": stab, "stab_lower": stab_lower, "stab_tol": stab_tol,
            "x_c": x_c, "disc": disc, "angle": angle}


def _cone_rows(loop: LoopData, spec: Spec, lin: dict, zeta_c: float, relax: float = 1.0) -> dict[str, np.ndarray]:
    """Complex left-side rows of each cone, scaled like the right sides; the spec's cones divided
    by ``relax`` (>= 1 while feasibility is being restored), the S rows for zeta = ``zeta_c``."""
    w = loop.omega_rad_s
    top_relax, margin = relax, spec.r_m / relax
    if loop.spec_relax is not None:  # per point (a scheduled design between its configurations)
        relax, top_relax = relax * loop.spec_relax, relax * loop.spec_relax[loop.top_index]
        margin = (spec.r_m / relax)[:, None]
    rows = {
        "margin": margin * loop.d_row / lin["abs_x"][:, None],
        "T": (loop.abs_w_t(spec) / (relax * lin["abs_p"]))[:, None] * loop.gn_row,
        # between the lines only Re(conj(P_c) P) >= 0 (zero left side): zeta is the data lines' figure
        "S": (np.where(loop.s_point, _s_target(loop, zeta_c), 0.0) / (w * lin["abs_p"]))[:, None] * loop.d_row,
    }
    if spec.alpha > 0:
        rows["U"] = (spec.alpha * loop.gain_scale / (relax * lin["abs_p"]))[:, None] * loop.n_row
    if spec.stiffness > 0:  # |G S| <= 1/K: K |G| |D| <= |P| (G = g / gain_scale)
        rows["GS"] = (spec.stiffness * np.abs(loop.g) / (loop.gain_scale * relax * lin["abs_p"]))[:, None] * loop.d_row
    rows["rolloff"] = loop.gn_row[loop.top_index] / (top_relax * TOP_LOOP_GAIN * lin["abs_d"])[:, None]
    return rows


def _s_target(loop: LoopData, zeta_c: float) -> float | np.ndarray:
    """The crossover the S cone holds at each point: zeta_c, or with per-point weights and floors
    (a gain-scheduled design, :attr:`LoopData.s_weight`) zeta_c times the weight, at least the floor."""
    if loop.s_weight is None:
        return zeta_c
    target = zeta_c * loop.s_weight
    return target if loop.s_floor is None else np.maximum(target, loop.s_floor)


def _kind_slack(rows: dict, lin: dict, x: np.ndarray) -> dict[str, np.ndarray]:
    """Per cone kind, right side - left side of the linearized constraint at x (s = 0), per data
    point (the right side must be positive too)."""
    rp = lin["a_p"] @ x
    rx = lin["a_x"] @ x
    out = {}
    for name, r in rows.items():
        if name == "rolloff":
            continue
        rhs = rx if name == "margin" else rp
        out[name] = np.minimum(rhs, rhs - np.abs(r @ x))
    return out


def _violated_peaks(slack: np.ndarray, config_index: np.ndarray) -> np.ndarray:
    """The worst point of each violated stretch (consecutive points with slack < 0 in one
    configuration; of equal worst slacks the first), so that constraint generation adds what
    binds, not every point of a stretch (on a dense grid, or a slack that wiggles along the
    stretch, local minima would be many). Compiled (fjrtune.solver._working_set)."""
    from ._working_set import violated_peaks  # here, not at import: numba

    return violated_peaks(slack, config_index)


def _neighbours(points: np.ndarray, same_as_next: np.ndarray) -> np.ndarray:
    """The points next to ``points`` (boolean mask) in the same configuration (``same_as_next``:
    :attr:`LoopData.same_as_next`). A violated peak joins the working set with them: the next
    step moves the peak a little, usually onto a neighbour, which would otherwise cost another
    round of constraint generation."""
    out = np.zeros_like(points)
    out[:-1] = points[1:] & same_as_next
    out[1:] |= points[:-1] & same_as_next
    return out


def _point_slack(rows: dict, lin: dict, x: np.ndarray, top_index: np.ndarray) -> np.ndarray:
    """Min over every cone of (right side - left side) of the linearized constraints at x, per
    point (lines and between them), the roll-off at the top frequencies included."""
    slack = np.min(list(_kind_slack(rows, lin, x).values()), axis=0)
    top = lin["a_d"] @ x - np.abs(rows["rolloff"] @ x)
    slack[top_index] = np.minimum(slack[top_index], top)
    return slack


def _global_ok(loop: LoopData, lin: dict, linear: np.ndarray, x: np.ndarray) -> bool:
    """The conditions that are not per data point: root placement and positivity, and stability
    (Re(conj(P_c) P) > 0 on every extension point; the denominator condition exactly)."""
    # a row held at or below zero (x_c on it) may be missed by a solver tolerance, as the linear rows
    stab_ok = np.where(lin["stab_lower"] > 0, lin["stab"] @ x > 0, lin["stab"] @ x >= lin["stab_lower"] - lin["stab_tol"])
    return bool(np.all(linear @ x >= -_ROW_TOL * np.linalg.norm(linear, axis=1)) and np.all(stab_ok) and loop.denominator_stays_stable(lin["x_c"], x, lin["disc"], lin["angle"]))


def _finite(lin: dict, rows: dict, weights: dict[str, np.ndarray], top_weights: np.ndarray) -> bool:
    """Whether a linearization's rows and weights are all finite (a degenerate one, e.g. |D_c| = 0
    on the boundary, has no subproblem to solve)."""
    data = [lin["a_p"], lin["a_x"], lin["a_d"], lin["stab"], top_weights] + list(rows.values()) + list(weights.values())
    return all(np.isfinite(a).all() for a in data)


def _solve_step(work: _Working, lin: dict, rows: dict, ws: dict[str, np.ndarray], weights: dict[str, np.ndarray], top_weights: np.ndarray, stab: np.ndarray,
                finite: bool) -> tuple[conic.Solve, np.ndarray | None]:
    """Build one iteration's subproblem (each cone kind on its working set ``ws``, ``weights``
    on every point, the stability rows ``stab``) and solve it; ``finite``: :func:`_finite` of the
    linearization (the same for each of its rounds of constraint generation, so asked once)."""
    if not finite:
        return conic.Solve(conic.SolverStatus.NON_FINITE_LINEARIZATION, None), None
    keys = [ws[name] for name in work.names]
    # (take: a gather of rows, several times faster than fancy indexing for these sizes)
    cone = np.concatenate([rows[name].take(k, axis=0) for name, k in zip(work.names, keys)] + [rows["rolloff"]])
    rhs = [(lin["a_x"] if name == "margin" else lin["a_p"]).take(k, axis=0) for name, k in zip(work.names, keys)] + [lin["a_d"]]
    linear = np.vstack([work.linear, lin["stab"].take(stab, axis=0), lin["escape"]])
    program = ConeProgram(
        rhs=np.concatenate(rhs) * (1 - _TIGHTEN),
        re=np.ascontiguousarray(cone.real),
        im=np.ascontiguousarray(cone.imag),
        weight=np.concatenate([weights[name].take(k) for name, k in zip(work.names, keys)] + [top_weights]),
        linear=linear,
        lower=np.r_[np.zeros(work.linear.shape[0]), lin["stab_lower"].take(stab), lin["escape_lower"]],
        s_cap=work.step_cap,
        basis=work.loop.solver_basis,
    )
    solved, x = conic.solve(program, clarabel_first=work.capped, any_point_at_cap=work.any_point_at_cap)
    work.capped = solved.at_cap
    return solved, x


def _working_set(act: dict[str, np.ndarray], work: _Working, forced: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """For each cone kind, per configuration the ``work.per_config[kind]`` points nearest to
    binding: points generated by an exact check first, then the local peaks of the activity on the
    data lines, then the largest on the lines, then points between the lines (which otherwise enter
    only when the exact check finds them violated). Each kind's points in index order.

    The order within each configuration is that of the key (configuration) * 8 + 3 - priority,
    ties in index order; the priority is 3 for a generated point, 1 + min(a, 1) at a local peak of
    the activity a on the lines (>= each neighbour it has), min(a, 1) elsewhere on the lines, -1
    between them; a NaN activity's point comes last in its configuration. Compiled
    (fjrtune.solver._working_set): a dozen numpy passes over every point, about 130 times a search.
    """
    from ._working_set import select  # here, not at import: numba (as fjrtune.solver._conic's solver)

    names = list(act)
    caps = np.array([work.per_config[name] for name in names], dtype=np.int64)
    points, counts = select(np.array([act[name] for name in names]), work.lines, work.other_config,
                            np.array([forced[name] for name in names]), work.key_config, work.first, work.sizes, caps)
    return {name: points[k, :counts[k]] for k, name in enumerate(names)}


def _escape_rows(loop: LoopData, lin: dict, points: np.ndarray) -> None:
    """The free denominator's rows at boundary ``points`` where a step's roots left the region, put
    in ``lin`` with their bounds (as the stability rows': the margin, or less where x_c is closer)."""
    if points.size == 0:
        lin["escape"], lin["escape_lower"] = np.zeros((0, loop.n_params)), np.zeros(0)
        return
    rows = loop.denominator_rows(lin["x_c"], points, lin["disc"], lin["angle"])
    lin["escape"] = rows
    lin["escape_lower"] = _row_bounds(rows @ lin["x_c"])


def _generate(work: _Working, lin: dict, rows: dict, act: dict, weights: dict, top_weights: np.ndarray, x: np.ndarray, forced: dict[str, np.ndarray], positive: bool) -> tuple[conic.Solve, np.ndarray | None, bool, int]:
    """Solve one linearization by constraint generation: solve on the working set, add the points
    the step violates (``forced``, updated in place), solve again, until the step holds on every
    point or no new point turns up. Returns (solver status, step, whether it holds everywhere,
    subproblems solved)."""
    loop = work.loop
    status, x_new = conic.Solve(conic.SolverStatus.NOT_SOLVED, None), None
    _escape_rows(loop, lin, work.escape)
    finite = _finite(lin, rows, weights, top_weights)
    for rounds in range(1, _ROUNDS + 1):
        ws = _working_set({name: act.get(name, np.zeros_like(act["T"])) for name in work.names}, work, forced)
        status, x_new = _solve_step(work, lin, rows, ws, weights, top_weights, work.stab_set(), finite)
        work.solves += 1
        work.last_resort += status.by_scs
        work.scs_solved += status.by_scs and x_new is not None
        if x_new is None:
            return status, None, False, rounds
        if positive:
            x_new = np.maximum(x_new, 0.0)
        viol = {name: _violated_peaks(sl, loop.config_index) for name, sl in _kind_slack(rows, lin, x_new).items()}
        # stability rows outside the subproblem that the step takes below its margin
        stab_viol = (lin["stab"] @ x_new < lin["stab_lower"]) & ~(work.stab_base | work.stab_forced)
        top_ok = np.all(lin["a_d"] @ x_new - np.abs(rows["rolloff"] @ x_new) >= 0)
        if not any(v.any() for v in viol.values()) and not stab_viol.any():
            if top_ok and rounds < _ROUNDS and not loop.denominator_stays_stable(lin["x_c"], x_new, lin["disc"], lin["angle"]):
                # the free denominator left its region between the boundary grid's points: its rows
                # at the boundary points nearest the escaped roots join the subproblem
                points = loop.escape_points(x_new, lin["disc"], lin["angle"])
                if points.size:
                    work.escape = np.r_[work.escape, points][-_MAX_ESCAPE_POINTS:]
                    _escape_rows(loop, lin, work.escape)
                    continue
            return status, x_new, bool(top_ok) and _global_ok(loop, lin, work.linear, x_new), rounds
        if not any(np.any(v & ~forced[name]) for name, v in viol.items()) and not stab_viol.any():
            break  # the violated points were in the working set: solver tolerance, shorten
        for name, v in viol.items():
            forced[name] |= v | _neighbours(v, loop.same_as_next)
        # with their neighbours (the extension's points of one configuration are in frequency order)
        grown = stab_viol.copy()
        grown[:-1] |= stab_viol[1:]
        grown[1:] |= stab_viol[:-1]
        work.stab_forced |= grown
        work.fit(forced)
    return status, x_new, False, rounds


def _max_step(loop: LoopData, rows: dict, lin: dict, linear: np.ndarray, x_c: np.ndarray, x_new: np.ndarray, iterations: int = 30) -> float:
    """Largest tau in [0, 1] (bisection) with x_c + tau (x_new - x_c) in the convex linearized set:
    every point, the linear rows and the stability conditions."""
    def ok(x: np.ndarray) -> bool:
        return bool(np.all(_point_slack(rows, lin, x, loop.top_index) >= 0)) and _global_ok(loop, lin, linear, x)

    if ok(x_new):
        return 1.0
    lo, hi = 0.0, 1.0
    dx = x_new - x_c
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if ok(x_c + mid * dx):
            lo = mid
        else:
            hi = mid
    return lo


def _worst_spec_point(loop: LoopData, spec: Spec, x: np.ndarray) -> Binding:
    """The spec's constraint (margin, T, U, roll-off) with the largest activity over all points,
    and where."""
    act = loop.activities(x, spec)
    act.pop("S")
    name = max(act, key=lambda n: float(np.max(act[n])))
    k = int(np.argmax(act[name]))
    return Binding(name, loop.names[loop.config_index[k]], _point_hz(loop, k), float(act[name][k]))


def _point_hz(loop: LoopData, k: int) -> float:
    """Point k's frequency in Hz as a binding reports it: 0 for a configuration's w -> 0 point."""
    first = k == 0 or loop.config_index[k - 1] != loop.config_index[k]
    return 0.0 if first and not loop.measured[k] else float(loop.omega_rad_s[k] / (2 * np.pi))


def _spec_activity(loop: LoopData, spec: Spec, x: np.ndarray) -> float:
    """The largest activity of the spec's constraints (margin, T, U, roll-off) over all points."""
    return _worst_spec_point(loop, spec, x).activity


def _restore_feasibility(work: _Working, x: np.ndarray, relax: float, positive: bool, max_iterations: int, cancel: CancelToken | None) -> tuple[np.ndarray, float, str]:
    """From a stabilizing x that misses the spec by the factor ``relax`` (its largest activity),
    shrink the factor to 1 with the same inner convex steps: each iteration asks a uniform relative
    margin s on every spec cone at the current factor; the S cone keeps Re(conj(P_c) P) >= 0 and
    the stability rows hold, so the loop stays stabilizing. Returns (x, factor reached, message)."""
    loop, spec = work.loop, work.spec
    forced = {name: np.zeros(loop.omega_rad_s.size, dtype=bool) for name in work.names}
    for _ in range(max_iterations):
        raise_if_cancelled(cancel)
        lin = _linear_rows(loop, spec, x, work.disc, work.angle)
        rows = _cone_rows(loop, spec, lin, 0.0, relax)
        act = loop.activities(x, spec)
        act.pop("S")
        top_weights = act.pop("rolloff")[loop.top_index] / relax
        weights = {name: (act[name] / relax if name in act else np.zeros_like(act["T"])) for name in work.names}
        status, x_new, clean, _ = _generate(work, lin, rows, act, weights, top_weights, x, forced, positive)
        if x_new is None:
            return x, relax, f"the convex subproblem could not be solved ({status})"
        tau = 1.0 if clean else _max_step(loop, rows, lin, work.linear, x, x_new)
        x_try = x + tau * (x_new - x)
        relax_try = _spec_activity(loop, spec, x_try)
        # progress, or inside the spec (a start 0.1 % outside cannot gain 2 % and be in)
        if not (relax_try < relax * (1 - _RESTORE_PROGRESS) or relax_try <= 1.0):
            if tau == 1.0 or not relax_try < relax:
                return x, relax, f"it stalls {100 * (relax - 1):.1f}% short of the spec"
            continue
        x, relax = x_try / np.linalg.norm(x_try), relax_try
        if relax <= 1.0:
            return x, relax, ""
    return x, relax, f"the iteration cap was reached {100 * (relax - 1):.1f}% short of the spec"


def _stiffness_of(loop: LoopData, spec: Spec, x: np.ndarray) -> float:
    """The dynamic stiffness x reaches over every point: min 1 / |G S| (the spec's K over its
    largest |K G S|)."""
    return spec.stiffness / float(np.max(loop.activities(x, spec)["GS"]))


def _raise_stiffness(work: _Working, x: np.ndarray, positive: bool, per_config: int, max_iterations: int,
                     cancel: CancelToken | None) -> tuple[np.ndarray, float, str]:
    """Bring a stabilizing x inside a spec with a stiffness bound K by continuation on K: from the
    stiffness x reaches, each stage asks at most _STIFFNESS_STEP times more and restores the spec at
    that K (:func:`_restore_feasibility`; a stage that stalls is tried again at the square root of
    its step, from the last controller inside the spec), until K. One restore from a start far below K relaxes
    every cone by the stiffness' factor and stalls (seen: the arm's joint 2 with K = 200 Nm/rad,
    whose automatic start reaches 145 with T at 136 % of its bound on the way); a step of 1.5 asks
    little of the others at a time. Returns (x, the largest activity at K, message)."""
    loop, spec = work.loop, work.spec
    # (from a thousandth of K at least: a start with G S unbounded somewhere reaches none)
    reached = min(max(_stiffness_of(loop, spec, x), 1e-3 * spec.stiffness), spec.stiffness)
    step, message = _STIFFNESS_STEP, ""
    for _ in range(_STIFFNESS_STAGES):
        target = min(spec.stiffness, reached * step)
        stage = replace(spec, stiffness=target)
        sub = _Working(loop, stage, per_config, work.linear, work.step_cap, work.disc, work.angle)
        relax = _spec_activity(loop, stage, x)
        x_stage = x
        if relax > 1.0:
            x_stage, relax, message = _restore_feasibility(sub, x, relax, positive, min(max_iterations, _RESTORE_ITERATIONS), cancel)
        if relax > 1.0:
            # a shorter stage from the last controller inside the spec
            step = float(np.sqrt(step))
            if step < 1.01:
                break
            continue
        x = x_stage
        if target >= spec.stiffness:
            return x, _spec_activity(loop, spec, x), ""
        reached = max(target, min(_stiffness_of(loop, spec, x), spec.stiffness))
    return x, _spec_activity(loop, spec, x), f"{message or 'it stalls'}: the continuation on K reached {reached:.4g} of K = {spec.stiffness:.4g}"


def _bindings(loop: LoopData, spec: Spec, x: np.ndarray, zeta: float, threshold: float = 0.98) -> list[Binding]:
    act = loop.activities(x, spec)
    act["S"] = act["S"] * zeta
    out = []
    for name, a in act.items():
        for i, cfg in enumerate(loop.names):
            idx = np.flatnonzero(loop.config_index == i)
            k = idx[np.argmax(a[idx])]
            if a[k] >= threshold:
                out.append(Binding(name, cfg, _point_hz(loop, int(k)), float(a[k])))
    return sorted(out, key=lambda b: -b.activity)


def low_end_findings(loop: LoopData, spec: Spec, x: np.ndarray, zeta: float, analysis: list[ConfigAnalysis]) -> tuple[bool, list[str]]:
    """What the data's low end says of a design: (limited, messages).

    ``limited`` when a configuration's loop has no gain crossover in the measured band or crosses
    below its lowest line (|L| < 1 there: the loop does nothing the data can see), or when
    |W_S S| <= 1 binds at a configuration's lowest point where it is held (zeta is then the
    floor of what was checked). The messages say so and what to measure; they also say when the
    design relies on the plant's asymptote below the data (the binding |W_S S| or |K G S| point,
    or a controller zero, below the lowest line), which is not a defect but is extrapolated.
    """
    msgs: list[str] = []
    limited = False
    lows = np.array([a.freq_hz[0] for a in analysis])
    for i, a in enumerate(analysis):
        if a.crossover_hz is None or abs(a.L[0]) < 1.0:
            limited = True
            if abs(a.L[0]) < 1.0:
                msgs.append(f"the crossover of configuration '{a.name}' lies below the lowest measured frequency {lows[i]:.3g} Hz "
                            f"(|L| = {abs(a.L[0]):.2g} there): measure down to {lows[i] / 10:.3g} Hz")
            else:
                msgs.append(f"the loop of configuration '{a.name}' has no gain crossover in the measured band: measure down to {lows[i] / 10:.3g} Hz")
    act = loop.activities(x, spec)
    s_act = act["S"] * zeta
    floor = loop.lowest_s_point
    # binding there while the loop does little (|S| >= 0.5): a loop whose |S| / w tends to a
    # constant (type 1: zeta is its velocity constant) binds at every low point, legitimately
    _, d, gn = loop.values(x)
    at_floor = (s_act[floor] >= 0.98) & (np.abs(d[floor]) >= 0.5 * np.abs(d[floor] + gn[floor]))
    for i in np.flatnonzero(at_floor):
        limited = True
        f = loop.omega_rad_s[floor[i]] / (2 * np.pi)
        msgs.append(f"|W_S S| <= 1 binds at {f:.3g} Hz on configuration '{loop.names[i]}', the lowest frequency it is held at: "
                    f"zeta measures the data's floor; measure down to {f / 10:.3g} Hz")
    below = ~loop.measured
    for name, what in (("S", "|W_S S| <= 1"), ("GS", "the dynamic stiffness bound")):
        a_k = s_act if name == "S" else act.get(name)
        if a_k is None or not a_k.size:
            continue
        k = int(np.argmax(a_k))
        # set below the data: binding there and not on the data (a type-1 loop's |S| / w is flat
        # at the low end and binds on both), and not at w -> 0, where G S -> 1 / C(0) whatever
        # the asymptote's inertia
        on_data = float(np.max(a_k[loop.measured]))
        if below[k] and k not in floor and a_k[k] >= 0.98 and on_data < 0.98 * a_k[k] and not (name == "S" and at_floor.any()):
            i = loop.config_index[k]
            msgs.append(f"{what} binds at {loop.omega_rad_s[k] / (2 * np.pi):.3g} Hz on configuration '{loop.names[i]}', below its lowest "
                        f"line {lows[i]:.3g} Hz, on the plant's low-frequency asymptote (extended from that line): measure down to "
                        f"{loop.omega_rad_s[k] / (2 * np.pi) / 3:.3g} Hz to confirm it")
    c = loop.controller(x)
    roots = np.roots(c.num) if c.num.size > 1 else np.zeros(0, dtype=complex)
    # a zero's frequency: |s|, or |ln z| / ts in z
    zeros = np.abs(roots) if c.ts_s is None else np.abs(np.log(roots[roots != 0])) / c.ts_s
    if zeros.size:
        low = float(np.min(zeros))
        if low < loop.measured_min_rad_s * (1 - 1e-6):
            msgs.append(f"the controller's lowest zero, at {low / (2 * np.pi):.3g} Hz, lies below the lowest measured frequency "
                        f"{loop.measured_min_rad_s / (2 * np.pi):.3g} Hz (the spec is held there on the plant's low-frequency "
                        f"asymptote): measure down to {low / (2 * np.pi) / 3:.3g} Hz to confirm it")
    return limited, msgs


def _pole_limit_rad_s(loop: LoopData, max_pole_rad_s: float | None) -> float:
    """The bound on a continuous controller's poles (:meth:`LoopData.root_rows`'s default when
    none is given), to which a start's poles beyond it are moved in."""
    return 10 * float(loop.omega_rad_s.max()) if max_pole_rad_s is None else max_pole_rad_s


def _pad_pole_rad_s(loop: LoopData, max_pole_rad_s: float | None) -> float:
    """Where a continuous start's missing poles go: a decade above the data, below the pole bound."""
    top = 10 * float(loop.omega_rad_s.max())
    return top if max_pole_rad_s is None else min(top, 0.5 * max_pole_rad_s)


def _infeasible(diagnosis: str, t0: float, structure: Structure, history: list | None = None, start: Controller | None = None, name: str = "automatic") -> SynthesisResult:
    seconds = time.perf_counter() - t0
    outcome = StartOutcome(name, start, 0.0, Status.INFEASIBLE, seconds, diagnosis)
    return SynthesisResult(None, 0.0, False, Status.INFEASIBLE, diagnosis, history or [], [], seconds, start, structure, starts=[outcome])


@single_blas_thread
@np.errstate(divide="ignore", invalid="ignore")  # a degenerate trial step gives inf/nan, rejected below
def synthesize(
    frf: FRFData,
    spec: Spec,
    structure: Structure = Structure(),
    initial: Controller | Start | None = None,
    *,
    max_iterations: int = 60,
    rel_tol: float = 1e-3,
    points_per_config: int = 12,
    plant_unstable_poles: int = 0,
    step_cap: float = 0.5,
    max_pole_rad_s: float | None = None,
    cancel: CancelToken | None = None,
    loop: LoopData | None = None,
    deadline: float | None = None,
    keep_going: Callable[[int, float], bool] | None = None,
    between: float = BETWEEN_LOG_SPACING,
) -> SynthesisResult:
    """Maximize the sensitivity crossover zeta over all configurations at once, from one start.

    Parameters
    ----------
    frf : FRFData
        One FRF per configuration (grids may differ).
    spec : Spec
        Margin circle and the T, U bounds.
    structure : Structure
        Controller orders, integrator, continuous or discrete.
    initial : Controller or Start, optional
        A controller of ``structure`` that stabilizes every configuration (the automatic start
        if not given). If it misses the spec, the synthesis first brings it inside (gain back-off,
        then convex restore steps), so the last design is a good start after a spec change.
    max_iterations : int
        Iteration cap.
    rel_tol : float
        Stop when a step that held on every point raised zeta by less than this fraction.
    points_per_config : int
        Initial size of each configuration's working set per cone kind (points the exact check
        finds violated are added; all points are checked). Each point is a cone of the
        subproblem, whose solve time grows with them: 12 per configuration costs fewer rounds of
        constraint generation than it saves.
    plant_unstable_poles : int
        Open-loop unstable poles of the plant, for the Nyquist checks.
    step_cap : float
        Largest relative rise of zeta asked of one iteration.
    max_pole_rad_s : float, optional
        Bound on the poles of a continuous controller (default 10 x the top data frequency);
        :func:`fjrtune.solver.design.design` sets it below the drive's Nyquist frequency.
    cancel : CancelToken, optional
        Checked before every subproblem; when set, :class:`~fjrtune.solver.cancel.Cancelled` is raised.
    loop : LoopData, optional
        ``LoopData.build(frf, structure, between=between)``, if the caller has it already (one
        built otherwise, or with other points between the lines, is built again).
    deadline : float, optional
        ``time.monotonic()`` value at which to stop with the best so far (status ``time_budget``);
        the same clock in every process.
    keep_going : callable, optional
        ``keep_going(iteration, zeta)`` after each iteration; False stops the descent (status
        ``abandoned``): a multi-start's way to stop its descents when it is cancelled.
    between : float
        Largest log-frequency step of the points between data lines where the spec is held too
        (docs/method.md, "Between the lines"); 0 for data that are a model evaluated on a grid as
        dense as wanted, where the points between lines would estimate nothing the model does not.

    Returns
    -------
    SynthesisResult
        Never raises for an infeasible spec: ``feasible`` is False and ``diagnosis`` says why.
    """
    t0 = time.perf_counter()
    if loop is None or loop.between != between:
        # the spec is held between the data lines too (docs/method.md, "Between the lines")
        loop = LoopData.build(frf, structure, between=between)
    name = initial.name if isinstance(initial, Start) else ("automatic" if initial is None else "given")
    try:
        start, trial, backed = _assessed_start(loop, spec, structure, initial, plant_unstable_poles, max_pole_rad_s)
    except InitialError as exc:
        return _infeasible(str(exc), t0, structure, name=name, start=initial if isinstance(initial, Controller) else None)
    first, relax = _backed_off(loop, spec, start, trial, backed, plant_unstable_poles)
    x = loop.coefficients(first)
    x = x / np.linalg.norm(x)
    # Positive coefficients (as in the paper) keep a continuous controller's poles and zeros stable.
    positive = structure.ts_s is None and bool(np.all(x >= 0))
    linear = np.vstack([loop.root_rows(x, max_pole_rad_s), np.eye(loop.n_params) if positive else np.zeros((loop.n_params, loop.n_params))])
    work = _Working(loop, spec, points_per_config, linear, step_cap, loop.pole_disc(x), loop.pole_angle(x))
    if relax > 1.0:
        if spec.stiffness > 0:
            x, relax, message = _raise_stiffness(work, x, positive, points_per_config, max_iterations, cancel)
        else:
            x, relax, message = _restore_feasibility(work, x, relax, positive, min(max_iterations, _RESTORE_ITERATIONS), cancel)
        if relax > 1.0:
            return _infeasible(f"{start.note}; restoring feasibility from the closest candidate failed: {message}", t0, structure, start=start.controller, name=name)
    descent = _Descent(x, loop.zeta(x), loop.controller(x))  # the start inside the spec: backed off or restored
    descent.history.append(IterationRecord(0, descent.zeta, time.perf_counter() - t0, "initial", 0.0, 0, descent.first))
    _descend(work, descent, positive, plant_unstable_poles, max_iterations, rel_tol, cancel, deadline, keep_going)
    return _result(frf, work, descent, structure, plant_unstable_poles, name, start, t0)


def _assessed_start(loop: LoopData, spec: Spec, structure: Structure, initial: Controller | Start | None,
                    plant_unstable_poles: int, max_pole_rad_s: float | None) -> tuple[Start, Start | None, tuple[Controller, float] | None]:
    """``initial`` (or the automatic start) assessed on every point, at the structure's full degree;
    also the start with its poles moved within the pole bound when that was taken (and its gain
    back-off, when it needs one). Raises :class:`InitialError`."""
    if initial is None:
        # screened on the lines (the screen weighs many candidates), then assessed between them
        start = find_initial(loop.lines_only(), spec, plant_unstable_poles, max_pole_rad_s)
        start = assess(loop, spec, start.controller, start.name, plant_unstable_poles)
    elif isinstance(initial, Start):
        # assessed again here: a start built on the lines alone may miss the spec between them
        start = assess(loop, spec, initial.controller, initial.name, plant_unstable_poles)
    else:
        start = assess(loop, spec, initial, "initial", plant_unstable_poles)
    padded = structure.full_degree(start.controller, _pad_pole_rad_s(loop, max_pole_rad_s))
    # a continuous start's poles beyond the pole bound are moved in (its root rows would
    # otherwise hold them at their own level, beyond the bound, where nothing the data show
    # can vouch for a lightly damped resonance), when the start stays stabilizing and a lower
    # gain brings it inside the spec; else it is taken as it is (a start that, moved in, meets the
    # spec at no lower gain may still descend, as it is, to a design within the spec on the true plants)
    moved = structure.poles_within(padded, _pole_limit_rad_s(loop, max_pole_rad_s))
    trial, backed = None, None  # the moved start, when taken, and its gain back-off
    if moved is not padded:
        try:
            candidate = assess(loop, spec, moved, start.name, plant_unstable_poles)
            backed = None if candidate.admissible else back_off_gain(loop, spec, moved, plant_unstable_poles)
            if candidate.admissible or backed is not None:
                trial = candidate
        except InitialError:
            pass
    if trial is not None:
        start = trial
    elif padded is not start.controller:
        start = assess(loop, spec, padded, start.name, plant_unstable_poles)
    return start, trial, backed


def _backed_off(loop: LoopData, spec: Spec, start: Start, trial: Start | None, backed: tuple[Controller, float] | None,
                plant_unstable_poles: int) -> tuple[Controller, float]:
    """The controller the descent starts from and the spec activity left for the convex restore
    (1 when the start, or its gain backed off, meets the spec)."""
    if start.admissible:
        return start.controller, 1.0
    # A lower gain often meets a slightly tighter spec at once (a slider step away from the
    # last design) and keeps most of its zeta; the convex restore ignores zeta.
    if trial is None:  # the moved start's back-off is known already
        backed = back_off_gain(loop, spec, start.controller, plant_unstable_poles)
    return (backed[0], 1.0) if backed is not None else (start.controller, start.activity)


@dataclass
class _Descent:
    """The state of one descent: the iterate and its zeta, the start inside the spec, the
    iterations so far, the accepted iterates, how it ended, and the steps the Nyquist test cut."""

    x: np.ndarray
    zeta: float
    first: Controller
    history: list[IterationRecord] = field(default_factory=list)
    accepted: list[np.ndarray] = field(default_factory=list)
    status: Status = Status.ITERATION_LIMIT
    diagnosis: str | None = None
    limited: int = 0


def _descend(work: _Working, d: _Descent, positive: bool, plant_unstable_poles: int, max_iterations: int, rel_tol: float,
             cancel: CancelToken | None, deadline: float | None, keep_going: Callable[[int, float], bool] | None) -> None:
    """Iterate from ``d``'s start until it converges, or stops (``d`` updated in place)."""
    loop, spec = work.loop, work.spec
    d.accepted.append(d.x)
    d.diagnosis = f"stopped at the iteration cap of {max_iterations}"
    forced = {name: np.zeros(loop.omega_rad_s.size, dtype=bool) for name in work.names}
    # the Nyquist test's counts, fixed by construction: the start's controller poles
    nyquist = ([m + d.first.boundary_poles() for m in loop.integrators], d.first.unstable_poles(), plant_unstable_poles)
    small = 0
    for it in range(1, max_iterations + 1):
        raise_if_cancelled(cancel)
        if deadline is not None and time.monotonic() > deadline:
            d.status, d.diagnosis = Status.TIME_BUDGET, f"stopped at the time budget after {it - 1} iterations"
            break
        ti = time.perf_counter()
        x, zeta = d.x, d.zeta
        lin = _linear_rows(loop, spec, x, work.disc, work.angle)
        rows = _cone_rows(loop, spec, lin, zeta)
        act = loop.activities(x, spec)
        act["S"] = act["S"] * zeta
        # generated points stay in the working set while they are near binding
        for name in forced:
            forced[name] &= act[name] >= _KEEP
        weights = {name: np.zeros_like(act["S"]) for name in work.names}
        weights["S"] = act["S"]  # zeta_c |D_c| / (w |P_c|): s is a relative rise of zeta
        if loop.s_floor is not None:  # a point held at its floor does not rise with s
            weights["S"] = np.where(zeta * loop.s_weight >= loop.s_floor, act["S"], 0.0)
        solver_status_, x_new, clean, solves = _generate(work, lin, rows, act, weights, np.zeros(loop.top_index.size), x, forced, positive)
        if x_new is None:
            d.status, d.diagnosis = Status.SOLVER_FAILED, f"iteration {it}: the convex subproblem could not be solved ({solver_status_}); kept the best controller so far"
            d.history.append(IterationRecord(it, zeta, time.perf_counter() - ti, str(solver_status_), 0.0, work.m, loop.controller(x), solves))
            break
        tau = 1.0 if clean else _max_step(loop, rows, lin, work.linear, x, x_new)
        tau = _nyquist_step(loop, x, x_new, tau, nyquist, d)
        x_try = x + tau * (x_new - x)
        zeta_try = loop.zeta(x_try) if tau > 0 else zeta
        gain = (zeta_try - zeta) / zeta
        if np.isfinite(zeta_try) and zeta_try > zeta:
            d.x, d.zeta = x_try / np.linalg.norm(x_try), zeta_try
            d.accepted.append(d.x)
        d.history.append(IterationRecord(it, d.zeta, time.perf_counter() - ti, str(solver_status_), tau, work.m, loop.controller(d.x), solves))
        # Converged when a step valid on every point gains little (or three shortened ones do).
        small = small + 1 if gain < rel_tol else 0
        if gain < rel_tol and (tau == 1.0 or small >= 3):
            d.status, d.diagnosis = Status.CONVERGED, None
            break
        if keep_going is not None and not keep_going(it, d.zeta):
            d.status, d.diagnosis = Status.ABANDONED, f"stopped by its caller after {it} iterations at zeta {d.zeta:.4g} rad/s"
            break


def _nyquist_step(loop: LoopData, x: np.ndarray, x_new: np.ndarray, tau: float, nyquist: tuple, d: _Descent) -> float:
    """``tau``, or the longest of its halvings whose iterate the Nyquist test on the data accepts
    (0 when none): the conditions of the step hold on the grid, and the test still sees the
    winding change when the grid is too coarse for the loop's phase."""
    if not (tau > 0 and unstable_config(loop, (x + tau * (x_new - x))[None, :], *nyquist)[0] >= 0):
        return tau
    taus = tau * 0.5 ** np.arange(1, 13)
    ok = unstable_config(loop, x[None, :] + taus[:, None] * (x_new - x)[None, :], *nyquist) < 0
    d.limited += 1
    return float(taus[ok][0]) if ok.any() else 0.0


def _result(frf: FRFData, work: _Working, d: _Descent, structure: Structure, plant_unstable_poles: int, name: str,
            start: Start, t0: float) -> SynthesisResult:
    """The descent's result: its last iterate that the Nyquist test on the data accepts, checked
    once more, with what the user must know."""
    loop, spec = work.loop, work.spec
    # Every iterate keeps the closed loops stable by construction; the Nyquist test on the data
    # checks it, and a rejection is reported, never passed off as convergence.
    warn: list[str] = []
    if d.limited:
        warn.append(f"the Nyquist test on the data shortened {d.limited} of {len(d.history) - 1} steps although the grid "
                    "conditions held: the frequency grid may be too coarse for the loop's phase; measure more lines "
                    "near the resonances and the crossover")
    for back, x_ok in enumerate(reversed(d.accepted)):
        controller = loop.controller(x_ok)
        analysis = analyze(controller, frf, spec, plant_unstable_poles)
        if all(a.stable for a in analysis):
            break
    else:
        return _infeasible(f"every iterate, the start included, failed the Nyquist test on the data ({len(d.accepted)} tried)",
                           t0, structure, d.history, start.controller, name)
    x, zeta, status, diagnosis = d.x, d.zeta, d.status, d.diagnosis
    if back:
        zeta, x = loop.zeta(x_ok), x_ok
        status = Status.REJECTED
        diagnosis = (f"the Nyquist test on the data rejected the last {back} of {len(d.accepted)} iterates; "
                     f"returned iterate {len(d.accepted) - 1 - back} (zeta {zeta:.4g} rad/s). The data may be too coarse "
                     "between points or the plant's unstable poles not given")
        warn.append(diagnosis)
    warn.extend(_solver_and_spec_warnings(work, x))
    limited, low_end = low_end_findings(loop, spec, x, zeta, analysis)
    warn.extend(low_end)
    if limited and status in (Status.CONVERGED, Status.ITERATION_LIMIT, Status.TIME_BUDGET):
        diagnosis = "the data's low end limits the design: " + low_end[0]
        status = Status.DATA_LIMITED
    seconds = time.perf_counter() - t0
    return SynthesisResult(
        controller=controller,
        zeta_rad_s=zeta,
        feasible=True,
        status=status,
        diagnosis=diagnosis,
        history=d.history,
        binding=_bindings(loop, spec, x, zeta),
        seconds=seconds,
        initial=d.first,
        structure=structure,
        analysis=analysis,
        starts=[StartOutcome(name, d.first, zeta, status, seconds, diagnosis or "")],
        warnings=warn,
    )


def _solver_and_spec_warnings(work: _Working, x: np.ndarray) -> list[str]:
    """What the user must know of the subproblems' solves and of the result's final spec check."""
    warn = []
    if work.last_resort:
        # Seen on discrete designs of order 3-4 with an integrator before their subproblems were
        # solved in delta-operator coordinates (LoopData.solver_basis); rarer since, and rarer
        # again with Clarabel's retry in scaled coordinates (fjrtune.solver._conic.solve), but not
        # ruled out, so it is said.
        warn.append(f"Clarabel could not solve {work.last_resort} of {work.solves} subproblems (numerically ill-conditioned, as "
                    f"when a controller pole is held at the edge of the region it is kept in); SCS, the last resort, "
                    f"solved {work.scs_solved} of them, less accurately and much more slowly")
    # Every accepted step holds the spec on the lines and between them by construction; checked
    # here once more (spec_check's tolerance), and said if it ever did not, never passed over.
    worst = _worst_spec_point(work.loop, work.spec, x)
    if worst.activity > 1.0 + spec_check.SPEC_TOL:
        warn.append(f"the result misses the spec by {100 * (worst.activity - 1):.2g}%: {worst.describe()}")
    return warn
