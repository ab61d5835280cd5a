"""Per-joint torque load of the drum strikes of the drumming task, and the tracking error they cause.

What is measured
----------------
For each controller set (default: the fjrtune and heuristic default arm controllers of
:func:`fjrtune.robot.controllers.design_controllers`) and each transition time (default 0.4 s
and 1.0 s), the drumming task (:func:`fjrtune.robot.drumming.run_drumming`, 8 strikes) is
simulated, and per joint j = 1..7 and per strike:

* ``I_j``: the torque impulse of the contact, the integral of tau_j dt (N m s), where
  tau(t) = J_tip(q)^T f(t) is the generalized (link-side) torque of the contact force
  f = f_n n (n the drum head's outward normal, f_n >= 0: the head pushes the tip up), J_tip the
  linear rows of the tip frame's Jacobian in ``LOCAL_WORLD_ALIGNED`` (the frame the simulator
  uses; the ``WORLD`` frame's linear rows would be the velocity of the point at the world
  origin and miss the moment p x f);
* ``max|tau_j|`` (N m) and the contact duration (ms, time with f_n > 0);
* ``M_jj``: the link inertia M(q)[j, j] at the first instant of contact (kg m^2), and the
  velocity kick I_j / M_jj (rad/s) (the other joints locked), with the rigid arm's coupled
  kick (M^-1 I)_j for comparison;
* the peak and the RMS link-angle tracking error q_ref - q of joint j in the 0.25 s from the
  contact start (mrad), and, from a second run of the same plan, noise seed and controllers
  with the drums moved 1 km down (no contact), the strike-induced part of the error
  dq = q_no_drums - q_drums over the same window (peak and RMS, mrad).

How tau_j is computed
---------------------
``SimResult.force_n`` holds, per 1 ms sample, only the *peak* force over the RK4 stages of
that sample, and the contact lasts a few tens of samples, so force_n times the Jacobian at
the logged q is a coarse (biased high) estimate. Instead, every sample k with
``force_n[k] > 0`` is integrated again from its logged state x_k = [q, theta, q', theta'] by the
simulator's own scheme: the same linear matrix ``Simulator.a_lin``, the held motor torque
B^-1 (tau_applied[k] - fc tanh(theta'_k / v_eps)), the drum chosen by the simulator's contact
gate, ``contact_substeps`` classical RK4 steps with Pinocchio's ABA and the contact law
f_n = max(0, k d - c d' . n) inside the head's radius. Each RK4 stage also returns
tau = f_n J_tip^T n, so the impulse is the RK4 quadrature h/6 (tau_1 + 2 tau_2 + 2 tau_3 +
tau_4) per substep (the weights with which the contact torque enters the integrated link
velocity), and max|tau_j| and the duration are taken on the substep grid (0.25 ms). The
re-integrated end state is compared with the logged x_{k+1}; the largest difference is
printed (it is at round-off level when the reconstruction is exact).

Run headless from the repository root::

    python scripts/strike_load.py                 # fjrtune + heuristic, transitions 0.4 and 1.0
    python scripts/strike_load.py --methods fjrtune --per-strike
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from fjrtune.robot.controllers import design_controllers
from fjrtune.robot.drumming import DrummingResult, run_drumming
from fjrtune.robot.drums import load_drums
from fjrtune.robot.model import mass_matrix
from fjrtune.robot.params import N_JOINTS, load_params
from fjrtune.robot._simulator import CONTACT_MARGIN_M, Simulator

N = N_JOINTS
AFTER_S = 0.25  # window after the contact start for the tracking error
LWA = pin.LOCAL_WORLD_ALIGNED


@dataclass
class StrikeLoad:
    """Per strike (rows, 8) and joint (columns, 7) where 2-D."""

    drum: np.ndarray            # (S,) drum index
    start_s: np.ndarray         # (S,) first substep grid point with f_n > 0
    duration_s: np.ndarray      # (S,)
    force_impulse_ns: np.ndarray  # (S,) integral of f_n dt
    peak_force_n: np.ndarray    # (S,)
    impulse_nms: np.ndarray     # (S, 7) integral of tau_j dt
    peak_tau_nm: np.ndarray     # (S, 7) max |tau_j|
    m_diag: np.ndarray          # (S, 7) M(q)[j, j] at contact start
    kick_coupled: np.ndarray    # (S, 7) (M^-1 I)_j
    err_peak: np.ndarray        # (S, 7) max |q_ref - q| in [start, start + AFTER_S]
    err_rms: np.ndarray         # (S, 7)
    derr_peak: np.ndarray       # (S, 7) max |q_nodrum - q| (strike-induced), nan without baseline
    derr_rms: np.ndarray        # (S, 7)
    simple_impulse_nms: np.ndarray  # (S, 7) sum_k force_n[k] J^T n (q_k) ts: the coarse estimate
    state_mismatch: float       # max |re-integrated x_{k+1} - logged x_{k+1}|

    @property
    def kick(self) -> np.ndarray:
        """I_j / M_jj (rad/s), (S, 7)."""
        return self.impulse_nms / self.m_diag


def _active_drums(tip: np.ndarray, drums) -> np.ndarray:
    """The simulator's contact gate on logged tip positions (n, 3): the drum index or -1."""
    c = np.array([d.centre_m for d in drums])
    nrm = np.array([d.normal for d in drums])
    r2 = (np.array([d.radius_m for d in drums]) + CONTACT_MARGIN_M) ** 2
    z_gate = np.max(c[:, 2] + np.array([d.radius_m for d in drums]) * np.sqrt(np.maximum(0.0, 1 - nrm[:, 2] ** 2))
                    + CONTACT_MARGIN_M)
    rel = tip[:, None, :] - c[None]                      # (n, D, 3)
    hgt = np.einsum("ndk,dk->nd", rel, nrm)
    ok = (hgt > -0.1) & (hgt < CONTACT_MARGIN_M) & (np.einsum("ndk,ndk->nd", rel, rel) - hgt ** 2 < r2)
    ok &= (tip[:, 2] < z_gate)[:, None]
    return np.where(ok.any(axis=1), np.argmax(ok, axis=1), -1)


def _reintegrate(model, data, tip_id, a_lin, x0, col, drum, n_sub, ts):
    """One contact sample again, as the simulator integrates it, with the contact torque of every stage.

    Returns the end state (28,), the link angles at the substep grid (n_sub, 7), and per substep
    and RK4 stage the normal force (n_sub, 4) and the contact torque J^T n f_n (n_sub, 4, 7).
    """
    a = a_lin.copy()
    a[3 * N:4 * N, 4 * N] = col
    cx, nx = drum.centre_m, drum.normal
    radius, stiff, damp = drum.radius_m, drum.stiffness_n_per_m, drum.damping_ns_per_m
    v_ = slice(2 * N, 3 * N)
    forces = np.zeros((n_sub, 4))
    taus = np.zeros((n_sub, 4, N))
    q_grid = np.empty((n_sub, N))

    def rhs(s, i, stage):
        d = a @ s
        q, v = s[:N], s[v_]
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacement(model, data, tip_id)
        rel = data.oMf[tip_id].translation - cx
        depth = -float(rel @ nx)
        if depth > 0.0 and float(rel @ rel) - depth * depth < radius * radius:
            vel = pin.getFrameVelocity(model, data, tip_id, LWA).linear
            f = stiff * depth - damp * float(vel @ nx)
            if f > 0.0:
                jac = pin.computeFrameJacobian(model, data, q, tip_id, LWA)
                forces[i, stage] = f
                taus[i, stage] = f * (nx @ jac[:3])
        d[v_] = pin.aba(model, data, q, v, d[v_] + taus[i, stage])
        return d

    h = ts / n_sub
    x = np.append(x0, 1.0)
    for i in range(n_sub):
        q_grid[i] = x[:N]
        k1 = rhs(x, i, 0)
        k2 = rhs(x + 0.5 * h * k1, i, 1)
        k3 = rhs(x + 0.5 * h * k2, i, 2)
        k4 = rhs(x + h * k3, i, 3)
        x = x + (h / 6.0) * (k1 + k4 + 2.0 * (k2 + k3))
    return x[:4 * N], q_grid, forces, taus


def strike_load(result: DrummingResult, baseline: DrummingResult | None = None) -> StrikeLoad:
    """Per strike and joint contact load and tracking error of one drumming run (see the module docstring)."""
    params = load_params()
    arm, sim, plan, drums = result.sim_arm, result.sim, result.plan, result.drums
    model, data, tip_id = arm.model, arm.model.createData(), arm.tip_frame_id
    ref_sim = Simulator(arm, params, drums)  # run_drumming's simulator: default substeps, same a_lin
    n_sub, ts = ref_sim.contact_substeps, params.ts_s
    h = ts / n_sub
    w_rk4 = np.array([1.0, 2.0, 2.0, 1.0]) * (h / 6.0)

    ks = np.flatnonzero(sim.force_n > 0)
    active = _active_drums(sim.tip_m[ks], drums)
    if np.any(active < 0):
        raise RuntimeError("a sample with contact force is outside every drum's contact gate")
    x_log = np.hstack([sim.q, sim.theta, sim.v, sim.theta_dot])
    fric = params.coulomb_friction_nm * np.tanh(sim.theta_dot[ks] * (1.0 / params.coulomb_velocity_rad_s))
    cols = (sim.tau_applied[ks] - fric) / params.motor_inertia_kgm2

    n_k = ks.size
    imp_k = np.empty((n_k, N))           # contact torque impulse per sample
    fimp_k = np.empty(n_k)
    peak_k = np.empty((n_k, N))
    peakf_k = np.empty(n_k)
    ncontact_k = np.empty(n_k, dtype=int)
    first_sub = np.full(n_k, -1)
    q_first = np.empty((n_k, N))
    jn_k = np.empty((n_k, N))            # J^T n at the logged q_k, for the coarse estimate
    mismatch = 0.0
    for i, (k, dr, col) in enumerate(zip(ks, active, cols)):
        x_end, q_grid, forces, taus = _reintegrate(model, data, tip_id, ref_sim.a_lin, x_log[k], col, drums[dr], n_sub, ts)
        if k + 1 < x_log.shape[0]:
            mismatch = max(mismatch, float(np.max(np.abs(x_end - x_log[k + 1]))))
        imp_k[i] = np.einsum("s,isj->j", w_rk4, taus)
        fimp_k[i] = float(np.sum(forces * w_rk4))
        grid_f, grid_tau = forces[:, 0], taus[:, 0]   # stage 1: the state on the substep grid
        peak_k[i] = np.abs(grid_tau).max(axis=0)
        peakf_k[i] = grid_f.max()
        on = grid_f > 0
        ncontact_k[i] = int(on.sum())
        if on.any():
            first_sub[i] = int(np.argmax(on))
            q_first[i] = q_grid[first_sub[i]]
        jac = pin.computeFrameJacobian(model, data, sim.q[k], tip_id, LWA)
        jn_k[i] = drums[dr].normal @ jac[:3]
    simple_k = sim.force_n[ks, None] * jn_k * ts

    # samples -> planned strikes: same drum, from 0.2 s before to 0.3 s after the planned time
    t_k = ks * ts
    strikes = plan.strikes
    n_s = len(strikes)
    t_plan = np.array([s.time_s for s in strikes])
    d_plan = np.array([s.drum for s in strikes])
    member = (active[None, :] == d_plan[:, None]) & (t_k[None, :] >= t_plan[:, None] - 0.2) \
        & (t_k[None, :] < t_plan[:, None] + 0.3)                                   # (S, n_k)
    if np.any(member.sum(axis=0) > 1) or not np.all(member.any(axis=0)):
        raise RuntimeError("contact samples do not map one-to-one onto the planned strikes")
    mf = member.astype(float)
    impulse = mf @ imp_k
    simple = mf @ simple_k
    fimp = mf @ fimp_k
    duration = (mf @ ncontact_k) * h
    peak_tau = np.where(member[:, :, None], peak_k[None], 0.0).max(axis=1)
    peak_f = np.where(member, peakf_k[None], 0.0).max(axis=1)
    # contact start: the first member sample whose substep grid has a positive force
    has = member & (first_sub >= 0)[None]
    if not np.all(has.any(axis=1)):
        raise RuntimeError("a planned strike has no contact (missed strike)")
    first = np.argmax(has, axis=1)                                                 # index into ks
    start = t_k[first] + first_sub[first] * h
    m_mats = np.array([mass_matrix(arm, data, q_first[i]) for i in first])         # (S, 7, 7)
    m_diag = np.einsum("sjj->sj", m_mats)
    kick_coupled = np.linalg.solve(m_mats, impulse[:, :, None])[:, :, 0]

    # tracking error in [start, start + AFTER_S]
    n_win = int(round(AFTER_S / ts)) + 1
    k0 = np.ceil(start / ts - 1e-9).astype(int)
    idx = np.minimum(k0[:, None] + np.arange(n_win)[None], sim.q.shape[0] - 1)     # (S, W)
    err = (plan.q - sim.q)[idx]                                                    # (S, W, 7)
    err_peak, err_rms = np.abs(err).max(axis=1), np.sqrt(np.mean(err ** 2, axis=1))
    if baseline is not None:
        derr = (baseline.sim.q - sim.q)[idx]
        derr_peak, derr_rms = np.abs(derr).max(axis=1), np.sqrt(np.mean(derr ** 2, axis=1))
    else:
        derr_peak = derr_rms = np.full((n_s, N), np.nan)
    return StrikeLoad(d_plan, start, duration, fimp, peak_f, impulse, peak_tau, m_diag, kick_coupled,
                      err_peak, err_rms, derr_peak, derr_rms, simple, mismatch)


def no_contact_drums(drums):
    """The same drums 1 km below: the plan and the gains stay, the tip never reaches a head."""
    return tuple(replace(d, centre_m=d.centre_m - np.array([0.0, 0.0, 1000.0])) for d in drums)


def format_summary(load: StrikeLoad, title: str) -> str:
    """Max over strikes per joint (M_jj: min..max)."""
    absmax = lambda a: np.nanmax(np.abs(a), axis=0)  # noqa: E731
    lines = [title,
             f"  strikes {load.drum.size}, contact {1e3 * load.duration_s.min():.2f}..{1e3 * load.duration_s.max():.2f} ms, "
             f"peak f_n {load.peak_force_n.max():.1f} N, max integral f_n dt {load.force_impulse_ns.max():.3f} N s; "
             f"re-integration vs logged state: max |dx| = {load.state_mismatch:.1e}",
             "  joint  max|I_j|  max|tau_j|  max dur   M_jj min..max   max|I/M_jj|  max|(M^-1 I)_j|"
             "  max|e| 0.25s  max rms e  max|de| strike  max rms de  I(force_n)/I",
             "         [N m s]     [N m]      [ms]      [kg m^2]        [rad/s]       [rad/s]     "
             "   [mrad]       [mrad]       [mrad]        [mrad]      [-]"]
    # joints 1 and 7 get no torque from a vertical force at the tip (joint 1's axis is vertical, the tip
    # lies on joint 7's axis): their impulses are round-off, and the coarse/exact ratio is not printed
    i_abs, s_abs = absmax(load.impulse_nms), absmax(load.simple_impulse_nms)
    for j in range(N):
        lines.append(
            f"  {j + 1:5d}  {i_abs[j]:8.4f}  {absmax(load.peak_tau_nm)[j]:10.3f}  {1e3 * load.duration_s.max():7.2f}"
            f"  {load.m_diag[:, j].min():6.4f}..{load.m_diag[:, j].max():6.4f}  {absmax(load.kick)[j]:11.4f}"
            f"  {absmax(load.kick_coupled)[j]:15.4f}  {1e3 * absmax(load.err_peak)[j]:12.3f}"
            f"  {1e3 * absmax(load.err_rms)[j]:9.3f}  {1e3 * absmax(load.derr_peak)[j]:14.3f}"
            f"  {1e3 * absmax(load.derr_rms)[j]:10.3f}  "
            + (f"{s_abs[j] / i_abs[j]:11.3f}" if i_abs[j] > 1e-9 else f"{'-':>11}"))
    return "\n".join(lines)


def format_strikes(load: StrikeLoad, drums) -> str:
    """Per strike: time, duration, force, and the signed impulses I_1..I_7."""
    lines = ["  drum  start [s]  dur [ms]  peak f [N]  int f dt [N s]  I_1..I_7 [N m s] (signed)"]
    for s in range(load.drum.size):
        lines.append(f"  {drums[load.drum[s]].name:>4}  {load.start_s[s]:9.4f}  {1e3 * load.duration_s[s]:8.2f}"
                     f"  {load.peak_force_n[s]:10.1f}  {load.force_impulse_ns[s]:14.4f}  "
                     + " ".join(f"{v:+8.4f}" for v in load.impulse_nms[s]))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", nargs="+", default=["fjrtune", "heuristic"], help="controller design methods")
    ap.add_argument("--transitions", nargs="+", type=float, default=[0.4, 1.0], help="transition times (s)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the no-contact runs (no strike-induced error)")
    ap.add_argument("--per-strike", action="store_true", help="also print each strike's signed impulses")
    args = ap.parse_args(argv)
    t_all = time.perf_counter()
    drums = load_drums()
    far = no_contact_drums(drums)
    for method in args.methods:
        t0 = time.perf_counter()
        controllers = design_controllers(method)
        print(f"{method}: controllers designed in {time.perf_counter() - t0:.1f} s", flush=True)
        for tr in args.transitions:
            t0 = time.perf_counter()
            res = run_drumming(controllers, transition_s=tr, drums=drums, method=method)
            base = None if args.no_baseline else run_drumming(controllers, transition_s=tr, drums=far, plan=res.plan,
                                                               method=method)
            load = strike_load(res, base)
            print()
            print(format_summary(load, f"{method}, transition {tr:g} s  ({time.perf_counter() - t0:.1f} s)"))
            if args.per_strike:
                print(format_strikes(load, drums))
            print(flush=True)
    print(f"total {time.perf_counter() - t_all:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
