"""Time-domain simulation of the flexible-joint Panda under its 1 kHz joint drives.

Spong's flexible-joint model, state x = [q, theta, q', theta'] (28 values):

    M(q) q'' + c(q, q') + g(q) = K (theta - q) + D (theta' - q') + J_tip^T f_contact
    B theta'' + K (theta - q) + D (theta' - q') + fv theta' + fc tanh(theta' / v_eps) = tau

integrated by classical RK4, ``substeps`` steps per control period and ``contact_substeps``
while the stick tip is at (or within a few millimetres of) a drum head. The link side is one
Pinocchio ABA call per RK4 stage; all linear terms, and the motor torque, are one 29 x 29
matrix-vector product on the state augmented with a constant 1. Coulomb friction (smoothed by
tanh) is evaluated once per control period at the sampled motor velocity and held, like the
torque; its smoothing velocity keeps that explicit update stable.

Drive realism: every sample k the encoders are read (link and motor angles, quantized), the
seven discrete controllers compute a torque; the command ``tau_cmd`` is that torque plus the
feedforward of sample k. A scheduled joint's controller (:class:`.drives.ScheduledDrives`) is
evaluated at theta_j = M(q_meas)[j, j] of the measured link angles of sample k (one Pinocchio
CRBA per sample, only when a joint is scheduled), clamped to its verified range, and run in
direct form I, whose state (past errors and commands) does not jump when the coefficients move. Like the Panda's torque interface, the drive adds gravity compensation
g(q_meas) from the measured link angles (``gravity_compensation``); the sum, saturated at the
torque limit, plus torque noise, is applied, zero-order held, during sample k + ``delay_samples``
(1: during the next sample).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import pinocchio as pin

from fjrtune.solver.cancel import CancelToken, raise_if_cancelled

from .drives import DriveBank
from .drums import Drum
from .model import Arm
from .params import N_JOINTS, RobotParams

N = N_JOINTS
# Contact mode starts when the tip is this close above a head (m) and within radius + margin.
CONTACT_MARGIN_M = 0.004
# Angles beyond two turns (far outside the joint limits) or speeds above 100 rad/s: diverged.
DIVERGED_RAD = 4 * math.pi
DIVERGED_RAD_S = 100.0


@dataclass
class Contact:
    """One contact interval of the stick tip with a drum head."""

    drum: int
    start_s: float
    end_s: float
    impact_velocity_m_s: float
    peak_force_n: float
    point_m: np.ndarray


class SimulationDiverged(ValueError):
    """The state left any plausible range: the controllers do not stabilize the arm."""


@dataclass
class SimResult:
    """Logged signals, one row per control sample k (at t_k, before the step to t_{k+1})."""

    t_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    theta: np.ndarray
    theta_dot: np.ndarray
    q_meas: np.ndarray
    theta_meas: np.ndarray
    tau_cmd: np.ndarray  # controller output + feedforward (without the drive's gravity compensation)
    tau_applied: np.ndarray
    tip_m: np.ndarray
    force_n: np.ndarray
    contacts: list[Contact] = field(default_factory=list)
    wall_s: float = 0.0
    contact_samples: int = 0
    final_state: np.ndarray | None = None

    @property
    def duration_s(self) -> float:
        return float(self.t_s.size * (self.t_s[1] - self.t_s[0])) if self.t_s.size > 1 else 0.0

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


def equilibrium_state(arm: Arm, params: RobotParams, q: np.ndarray) -> np.ndarray:
    """The static state at link pose ``q``: theta = q + K^-1 g(q), zero velocities."""
    data = arm.model.createData()
    g = pin.computeGeneralizedGravity(arm.model, data, np.asarray(q, dtype=float))
    x = np.zeros(4 * N)
    x[:N] = q
    x[N:2 * N] = q + g / params.stiffness_nm_per_rad
    return x


def energy(arm: Arm, params: RobotParams, x: np.ndarray, data: pin.Data | None = None) -> float:
    """Total mechanical energy: link and motor kinetic, spring and gravity potential (J)."""
    data = data or arm.model.createData()
    q, th, v, thd = x[:N], x[N:2 * N], x[2 * N:3 * N], x[3 * N:4 * N]
    kin = pin.computeKineticEnergy(arm.model, data, q, v)
    pot = pin.computePotentialEnergy(arm.model, data, q)
    spring = 0.5 * float(np.sum(params.stiffness_nm_per_rad * (th - q) ** 2))
    motor = 0.5 * float(np.sum(params.motor_inertia_kgm2 * thd**2))
    return float(kin + pot + spring + motor)


def _unit_axis(normal: Sequence[float]) -> int:
    """i if ``normal`` is exactly the unit vector e_i, else -1."""
    n = [float(c) for c in normal]
    return next((i for i in range(3) if n[i] == 1.0 and n[i - 1] == 0.0 and n[i - 2] == 0.0), -1)


class Simulator:
    """The flexible-joint arm with drives, encoders and (optionally) drums.

    Parameters
    ----------
    arm : Arm
    params : RobotParams
    drums : sequence of Drum
    substeps : int
        RK4 steps per control period without contact.
    contact_substeps : int
        RK4 steps per control period while the tip is at a drum head.
    seed : int or None
        Seed of the torque noise.
    gravity_compensation : bool
        The drive adds g(q_meas) to every command (True, like the Panda), or not.
    """

    def __init__(self, arm: Arm, params: RobotParams, drums: Sequence[Drum] = (), substeps: int = 1,
                 contact_substeps: int = 4, seed: int | None = 0, gravity_compensation: bool = True) -> None:
        if int(substeps) < 1 or int(contact_substeps) < 1:
            raise ValueError("substeps and contact_substeps must be >= 1")
        self.arm = arm
        self.params = params
        self.drums = tuple(drums)
        self.substeps = int(substeps)
        self.contact_substeps = int(contact_substeps)
        self.seed = seed
        self.gravity_compensation = bool(gravity_compensation)
        k, d = params.stiffness_nm_per_rad, params.damping_nms_per_rad
        b, fv = params.motor_inertia_kgm2, params.viscous_friction_nms_per_rad
        # x = [q, theta, q', theta', 1]; dx = a_lin @ x except rows 2N:3N (spring torque -> ABA).
        a = np.zeros((4 * N + 1, 4 * N + 1))
        q_, th_, v_, w_ = slice(0, N), slice(N, 2 * N), slice(2 * N, 3 * N), slice(3 * N, 4 * N)
        a[q_, v_] = np.eye(N)
        a[th_, w_] = np.eye(N)
        a[v_, q_] = -np.diag(k)
        a[v_, th_] = np.diag(k)
        a[v_, v_] = -np.diag(d)
        a[v_, w_] = np.diag(d)
        a[w_, q_] = np.diag(k / b)
        a[w_, th_] = -np.diag(k / b)
        a[w_, v_] = np.diag(d / b)
        a[w_, w_] = -np.diag((d + fv) / b)
        self.a_lin = a

    def run(self, x0: np.ndarray, bank: DriveBank, reference: np.ndarray, feedforward: np.ndarray,
            controller_state: np.ndarray | None = None, initial_torque: np.ndarray | None = None,
            cancel: CancelToken | None = None,
            progress: Callable[[str, int, int], None] | None = None) -> SimResult:
        """Simulate ``len(reference)`` control samples.

        Parameters
        ----------
        x0 : ndarray (28,)
            Initial state [q, theta, q', theta'].
        bank : DriveBank
            The joint controllers; sample time must equal ``params.ts_s``.
        reference : ndarray (n, 14)
            Per sample: link-angle references (columns 0-6) and motor-angle references (7-13);
            each drive uses the half its ``feedback`` names.
        feedforward : ndarray (n, 7)
            Torque added to the controller output at each sample (feedforward, excitation);
            gravity compensation is the drive's (see ``gravity_compensation``).
        controller_state : ndarray, optional
            Initial state of the fixed controllers (``bank.n_states``, default zeros); scheduled
            joints start at rest (zero past errors and commands).
        initial_torque : ndarray (7,), optional
            The torque applied before the first computed one arrives (default: feedforward[0]
            plus the gravity compensation at x0).
        cancel : CancelToken, optional
            Checked every 500 samples; when set, :class:`fjrtune.solver.cancel.Cancelled` is raised.
        progress : callable, optional
            ``progress("samples simulated", k, n)`` every 500 samples and once at the end (k = n);
            the callers turn samples into what the user knows (drums played, experiments).

        Returns
        -------
        SimResult
        """
        p = self.params
        ts = p.ts_s
        if abs(bank.ts_s - ts) > 1e-12:
            raise ValueError(f"controllers run at ts={bank.ts_s} s but the drive samples at {ts} s")
        reference = np.ascontiguousarray(reference, dtype=float)
        feedforward = np.ascontiguousarray(feedforward, dtype=float)
        n_steps = reference.shape[0]
        if reference.shape != (n_steps, 2 * N) or feedforward.shape != (n_steps, N):
            raise ValueError(f"reference must be (n, {2 * N}) and feedforward (n, {N}); got {reference.shape}, {feedforward.shape}")
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (4 * N,):
            raise ValueError(f"initial state must have {4 * N} values, got {x0.shape}")
        model = self.arm.model
        data = model.createData()
        tip_id = self.arm.tip_frame_id
        aba = pin.aba
        fk = pin.forwardKinematics
        ufp = pin.updateFramePlacement
        frame_velocity = pin.getFrameVelocity
        frame_jacobian = pin.computeFrameJacobian
        world = pin.LOCAL_WORLD_ALIGNED
        pos = data.oMf[tip_id].translation  # a view: follows every updateFramePlacement
        # ufuncs writing into preallocated buffers: the loop allocates (almost) no arrays; bound
        # ndarray.dot(v, out) and 0-d array scalars are the cheapest calls for these small sizes
        mul, add, sub = np.multiply, np.add, np.subtract
        tanh, rint, minimum, maximum = np.tanh, np.rint, np.minimum, np.maximum

        a_lin = self.a_lin.copy()
        lin = a_lin.dot
        col = a_lin[3 * N:4 * N, 4 * N]  # view: B^-1 (tau - Coulomb friction), set every sample
        binv = 1.0 / p.motor_inertia_kgm2
        fc = p.coulomb_friction_nm
        inv_eps = np.array(1.0 / p.coulomb_velocity_rad_s)
        use_coulomb = bool(np.any(fc * binv > 0))
        lim = p.torque_limit_nm
        neg_lim = -lim
        rng = np.random.default_rng(self.seed)
        noise = rng.standard_normal((n_steps, N)) * p.torque_noise_nm
        res = np.concatenate([np.full(N, p.link_resolution_rad), np.full(N, p.motor_resolution_rad)])
        quantize = bool(np.all(res > 0))
        inv_res = 1.0 / np.where(res > 0, res, 1.0)

        g_mat = bank.G
        nc = bank.n_states
        z = np.zeros(nc + 2 * N)
        if controller_state is not None:
            z[:nc] = controller_state
        z_x, z_e = z[:nc], z[nc:]
        w = np.empty(N + nc)
        controllers = g_mat.dot
        w_u, w_x = w[:N], w[N:]
        # scheduled joints: direct form I at theta = M(q_meas)[j, j]; None keeps the fixed path as it was
        sched = bank.scheduled_drives()
        if sched is not None:
            crba = pin.crba
            s_joints, s_cols = sched.joints, sched.columns
            s_diag = s_joints * (N + 1)  # M[j, j] in the flattened 7 x 7 (take: the cheapest gather)
            s_step = sched.step
        delay = p.delay_samples
        gcomp = self.gravity_compensation
        gravity = pin.computeGeneralizedGravity
        if initial_torque is not None:
            first = np.array(initial_torque, dtype=float)
        else:
            first = np.array(feedforward[0], dtype=float)
            if gcomp:
                first = first + gravity(model, data, x0[:N])
        # drive torques by the sample they are applied in: row k + delay is computed at sample k
        drive = np.empty((n_steps + delay, N))
        drive[:delay] = first
        applied = np.empty(N)
        fric = np.empty(N)

        # per drum: centre, normal, radius, stiffness, damping, and the axis the normal is (or -1)
        drum_f = [(tuple(d.centre_m), tuple(d.normal), d.radius_m, d.stiffness_n_per_m, d.damping_ns_per_m,
                   _unit_axis(d.normal)) for d in self.drums]
        drum_gate = [(c, n, (r + CONTACT_MARGIN_M) ** 2) for c, n, r, *_ in drum_f]
        # the tip can only touch a head below this height (horizontal-ish heads)
        z_gate = max((c[2] + r * math.sqrt(max(0.0, 1 - n[2] ** 2)) + CONTACT_MARGIN_M
                      for c, n, r, *_ in drum_f), default=-math.inf)

        log_x = np.empty((n_steps, 4 * N))
        log_cmd = np.empty((n_steps, N))
        log_tip = np.full((n_steps, 3), np.nan)
        log_f = np.zeros(n_steps)
        contacts: list[Contact] = []

        v_ = slice(2 * N, 3 * N)
        # state x = [q, theta, q', theta', 1], updated in place; xs the RK4 stage state, k1..k4
        # the stage derivatives; *_q, *_v views of their link angles and velocities
        x = np.append(x0, 1.0)
        x_q, x_v, x_m, x_w, x_log = x[:N], x[v_], x[:2 * N], x[3 * N:4 * N], x[:4 * N]
        xs = np.empty_like(x)
        xs_q, xs_v = xs[:N], xs[v_]
        k1, k2, k3, k4, tmp = (np.empty_like(x) for _ in range(5))
        k1_v, k2_v, k3_v, k4_v = k1[v_], k2[v_], k3[v_], k4[v_]
        m = np.empty(2 * N) if quantize else x_m  # encoder readings
        m_q = m[:N]
        free_h, contact_h = ((np.array(h), np.array(0.5 * h), np.array(h / 6.0))
                             for h in (ts / self.substeps, ts / self.contact_substeps))
        two = np.array(2.0)
        n_free, n_contact = self.substeps, self.contact_substeps
        active = -1
        current: Contact | None = None
        peak = [0.0]

        def f_contact(src: np.ndarray, src_q: np.ndarray, src_v: np.ndarray, dst: np.ndarray, dst_v: np.ndarray) -> None:
            """dst = dx/dt at src with the contact force of drum ``active``."""
            lin(src, dst)
            fk(model, data, src_q, src_v)
            ufp(model, data, tip_id)
            px, py, pz = pos.tolist()
            (cx, cy, cz), (nx, ny, nz), radius, stiff, damp, axis = drum_f[active]
            dx, dy, dz = px - cx, py - cy, pz - cz
            depth = -(dx * nx + dy * ny + dz * nz)
            tau_link = dst_v
            if depth > 0.0 and dx * dx + dy * dy + dz * dz - depth * depth < radius * radius:
                vx, vy, vz = frame_velocity(model, data, tip_id, world).linear.tolist()
                force = stiff * depth - damp * (vx * nx + vy * ny + vz * nz)
                if force > 0.0:
                    jac = frame_jacobian(model, data, src_q, tip_id, world)
                    # J_lin^T n: for a head normal along an axis exactly that row (0 J + 1 J = J)
                    tau_link = tau_link + force * (jac[axis] if axis >= 0 else nx * jac[0] + ny * jac[1] + nz * jac[2])
                    if force > peak[0]:
                        peak[0] = force
            dst_v[:] = aba(model, data, src_q, src_v, tau_link)

        n_in_contact = 0
        t_start = time.perf_counter()
        for k in range(n_steps):
            log_x[k] = x_log
            if k % 500 == 0:
                raise_if_cancelled(cancel)  # a closed dashboard tab stops its preview within 0.5 s simulated
                if progress is not None:
                    progress("samples simulated", k, n_steps)
            if k % 50 == 0 and not (np.abs(x[:2 * N]).max() < DIVERGED_RAD and np.abs(x[2 * N:4 * N]).max() < DIVERGED_RAD_S):
                raise SimulationDiverged(
                    f"simulation diverged at t = {k * ts:.3f} s (a joint beyond two turns or faster than "
                    f"{DIVERGED_RAD_S:g} rad/s): the joint controllers do not stabilize the flexible-joint arm; check the gains")
            # encoders, then the controllers: [u; x_next] = G [x; r - m]
            if quantize:
                mul(x_m, inv_res, out=m)
                rint(m, out=m)
                mul(m, res, out=m)
            sub(reference[k], m, out=z_e)
            controllers(z, w)
            z_x[:] = w_x
            if sched is not None:
                w_u[s_joints] = s_step(crba(model, data, m_q).take(s_diag), z_e[s_cols])
            cmd = log_cmd[k]
            add(w_u, feedforward[k], out=cmd)
            if gcomp:
                add(cmd, gravity(model, data, m_q), out=drive[k + delay])
            else:
                drive[k + delay] = cmd
            maximum(drive[k], neg_lim, out=applied)
            minimum(applied, lim, out=applied)
            add(applied, noise[k], out=applied)
            if use_coulomb:
                mul(x_w, inv_eps, out=fric)
                tanh(fric, out=fric)
                mul(fc, fric, out=fric)
                sub(applied, fric, out=fric)
                mul(fric, binv, out=col)
            else:
                mul(applied, binv, out=col)

            # tip position and contact mode
            active = -1
            if drum_f:
                fk(model, data, x_q)
                ufp(model, data, tip_id)
                log_tip[k] = pos
                px, py, pz = pos.tolist()
                if pz < z_gate:
                    for i, ((cx, cy, cz), (nx, ny, nz), r2) in enumerate(drum_gate):
                        dx, dy, dz = px - cx, py - cy, pz - cz
                        hgt = dx * nx + dy * ny + dz * nz
                        if -0.1 < hgt < CONTACT_MARGIN_M and dx * dx + dy * dy + dz * dz - hgt * hgt < r2:
                            active = i
                            break

            if active < 0:
                h, h2, h6 = free_h
                for _ in range(n_free):
                    # classical RK4, x <- x + h/6 (k1 + k4 + 2 (k2 + k3)), link side by ABA
                    lin(x, k1)
                    k1_v[:] = aba(model, data, x_q, x_v, k1_v)
                    mul(k1, h2, out=xs)
                    add(x, xs, out=xs)
                    lin(xs, k2)
                    k2_v[:] = aba(model, data, xs_q, xs_v, k2_v)
                    mul(k2, h2, out=xs)
                    add(x, xs, out=xs)
                    lin(xs, k3)
                    k3_v[:] = aba(model, data, xs_q, xs_v, k3_v)
                    mul(k3, h, out=xs)
                    add(x, xs, out=xs)
                    lin(xs, k4)
                    k4_v[:] = aba(model, data, xs_q, xs_v, k4_v)
                    add(k2, k3, out=tmp)
                    mul(tmp, two, out=tmp)
                    add(k1, k4, out=k1)
                    add(k1, tmp, out=k1)
                    mul(k1, h6, out=k1)
                    add(x, k1, out=x)
                if current is not None:
                    current.end_s = k * ts
                    contacts.append(current)
                    current = None
            else:
                n_in_contact += 1
                h, h2, h6 = contact_h
                peak[0] = 0.0
                for sub_k in range(n_contact):
                    f_contact(x, x_q, x_v, k1, k1_v)
                    mul(k1, h2, out=xs)
                    add(x, xs, out=xs)
                    f_contact(xs, xs_q, xs_v, k2, k2_v)
                    mul(k2, h2, out=xs)
                    add(x, xs, out=xs)
                    f_contact(xs, xs_q, xs_v, k3, k3_v)
                    mul(k3, h, out=xs)
                    add(x, xs, out=xs)
                    f_contact(xs, xs_q, xs_v, k4, k4_v)
                    if peak[0] > 0.0 and current is None:
                        # contact starts in this substep: impact velocity and point at its start
                        fk(model, data, x_q, x_v)
                        ufp(model, data, tip_id)
                        vel = frame_velocity(model, data, tip_id, world).linear
                        current = Contact(active, (k + sub_k / n_contact) * ts, k * ts,
                                          float(-np.dot(vel, self.drums[active].normal)), 0.0, pos.copy())
                    add(k2, k3, out=tmp)
                    mul(tmp, two, out=tmp)
                    add(k1, k4, out=k1)
                    add(k1, tmp, out=k1)
                    mul(k1, h6, out=k1)
                    add(x, k1, out=x)
                log_f[k] = peak[0]
                if current is not None:
                    current.peak_force_n = max(current.peak_force_n, peak[0])
                    if peak[0] == 0.0:
                        current.end_s = k * ts
                        contacts.append(current)
                        current = None
        wall = time.perf_counter() - t_start
        if progress is not None:
            progress("samples simulated", n_steps, n_steps)
        if current is not None:
            current.end_s = n_steps * ts
            contacts.append(current)

        # measurements and applied torques, recomputed from the logs exactly as the loop did
        if quantize:
            meas = rint(log_x[:, :2 * N] * inv_res) * res
        else:
            meas = log_x[:, :2 * N].copy()
        applied_log = np.minimum(np.maximum(drive[:n_steps], neg_lim), lim) + noise
        return SimResult(
            t_s=np.arange(n_steps) * ts,
            q=log_x[:, :N], theta=log_x[:, N:2 * N], v=log_x[:, 2 * N:3 * N], theta_dot=log_x[:, 3 * N:],
            q_meas=meas[:, :N], theta_meas=meas[:, N:],
            tau_cmd=log_cmd, tau_applied=applied_log, tip_m=log_tip, force_n=log_f,
            contacts=contacts, wall_s=wall, contact_samples=n_in_contact, final_state=x[:4 * N].copy(),
        )
