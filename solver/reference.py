"""The paper's convex-concave formulation, written straightforwardly, for comparison only.

Every iteration rebuilds one cvxpy problem over every data point with the paper's substitutions
(METHOD.md eqs. 18-34): Phi = 2 Re(conj(P_c) P) - |P_c|^2 <= |P|^2, each bound |X| <= |P| as
|X|^2 <= Phi, and zeta through gamma: |D|^2 <= w^2 gamma Phi with zeta^2 <= 2 zeta_c^2 - gamma zeta_c^4
(which caps zeta at sqrt(2) zeta_c per iteration). :func:`fjrtune.solver.synthesis.synthesize` is
the method fjrtune uses; this module exists so benchmarks and tests can compare against it.
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from .controller import Controller, Structure
from .frf import FRFData
from .initial import find_initial
from .loop_data import TOP_LOOP_GAIN, LoopData
from .specs import Spec
from .threads import single_blas_thread
from .synthesis import IterationRecord


def _squared_le(vec_re, vec_im, phi):
    """|v|^2 <= phi per point, as second-order cones: |[2 v, 1 - phi]| <= 1 + phi."""
    return cp.SOC(1 + phi, cp.vstack([2 * vec_re, 2 * vec_im, 1 - phi]), axis=0)


@single_blas_thread
def synthesize_reference(
    frf: FRFData,
    spec: Spec,
    structure: Structure = Structure(),
    initial: Controller | None = None,
    *,
    max_iterations: int = 60,
    rel_tol: float = 1e-3,
) -> tuple[Controller, float, list[IterationRecord]]:
    """The paper's iteration on every point, rebuilt and solved each iteration.

    Returns
    -------
    controller : Controller
    zeta_rad_s : float
    history : list of IterationRecord
    """
    loop = LoopData.build(frf, structure)
    if initial is None:
        initial = find_initial(frf, spec, structure)
    x_c = loop.coefficients(initial)
    x_c = x_c / np.linalg.norm(x_c)
    zeta_c = loop.zeta(x_c)
    history = [IterationRecord(0, zeta_c, 0.0, "initial", 0.0, 0)]
    w = loop.omega_rad_s
    w_t = np.abs(spec.w_t(w))
    positive = structure.ts_s is None
    for it in range(1, max_iterations + 1):
        t0 = time.perf_counter()
        x = cp.Variable(loop.n_params)
        zeta = cp.Variable()
        gamma = cp.Variable(nonneg=True)
        p_row = loop.d_row + loop.gn_row
        x_row = loop.gn_row + spec.sigma * loop.d_row
        p_c = p_row @ x_c
        xm_c = x_row @ x_c
        # Each point's constraints divided by |P_c|^2 (or |X_c|^2): the same set, better scaled.
        sp = 1.0 / np.abs(p_c)
        sx = 1.0 / np.abs(xm_c)
        phi = 2 * ((np.conj(p_c) * sp**2)[:, None] * p_row).real @ x - 1.0
        phi_x = 2 * ((np.conj(xm_c) * sx**2)[:, None] * x_row).real @ x - 1.0
        d_re, d_im = (loop.d_row * sp[:, None]).real, (loop.d_row * sp[:, None]).imag
        cons = [
            _squared_le(spec.r_m * (loop.d_row * sx[:, None]).real @ x, spec.r_m * (loop.d_row * sx[:, None]).imag @ x, phi_x),
            _squared_le(((w_t * sp)[:, None] * loop.gn_row).real @ x, ((w_t * sp)[:, None] * loop.gn_row).imag @ x, phi),
            # |D|^2 <= w^2 gamma Phi: rotated cone |[2 D, w^2 gamma - Phi]| <= w^2 gamma + Phi
            cp.SOC(cp.multiply(w**2, gamma) + phi, cp.vstack([2 * d_re @ x, 2 * d_im @ x, cp.multiply(w**2, gamma) - phi]), axis=0),
            # zeta^2 <= 2 zeta_c^2 - gamma zeta_c^4
            cp.SOC(1 + 2 * zeta_c**2 - gamma * zeta_c**4, cp.hstack([2 * zeta, 1 - 2 * zeta_c**2 + gamma * zeta_c**4])),
        ]
        # fjrtune's roll-off at each configuration's top frequency, in the paper's style:
        # |G N / l|^2 <= 2 Re(conj(D_c) D) - |D_c|^2 (scaled by |D_c|^2)
        top = loop.top_index
        d_c = loop.d_row[top] @ x_c
        sd = 1.0 / np.abs(d_c)
        phi_d = 2 * ((np.conj(d_c) * sd**2)[:, None] * loop.d_row[top]).real @ x - 1.0
        g_top = (sd / TOP_LOOP_GAIN)[:, None] * loop.gn_row[top]
        cons.append(_squared_le(g_top.real @ x, g_top.imag @ x, phi_d))
        if spec.alpha > 0:
            u = (spec.alpha * loop.gain_scale * sp)[:, None] * loop.n_row
            cons.append(_squared_le(u.real @ x, u.imag @ x, phi))
        if positive:
            cons += [x >= 0, loop.root_rows() @ x >= 0]
        prob = cp.Problem(cp.Maximize(zeta), cons)
        try:
            prob.solve(solver="CLARABEL")
        except cp.error.SolverError:
            history.append(IterationRecord(it, zeta_c, time.perf_counter() - t0, "solver_error", 0.0, w.size))
            break
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or x.value is None:
            history.append(IterationRecord(it, zeta_c, time.perf_counter() - t0, str(prob.status), 0.0, w.size))
            break
        x_new = np.asarray(x.value)
        zeta_new = loop.zeta(x_new)
        gain = (zeta_new - zeta_c) / zeta_c
        if zeta_new > zeta_c:
            x_c, zeta_c = x_new, zeta_new
        history.append(IterationRecord(it, zeta_c, time.perf_counter() - t0, str(prob.status), 1.0, w.size))
        if gain < rel_tol:
            break
    return loop.controller(x_c), zeta_c, history
