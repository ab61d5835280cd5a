"""Inverse kinematics and joint-space trajectories for the drumming task.

Strike and approach poses come from damped-least-squares IK on the stick tip position with the
stick pointing down (5 task rows: tip position and the stick axis), with a null-space pull to a
nominal posture. Trajectories are quintic segments in joint space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .model import Arm

# A ready pose with the stick pointing down, in front of the robot.
NOMINAL_POSE_RAD = np.array([0.0, -0.5, 0.0, -1.8, 0.0, 1.3, 0.785])


def _task(arm: Arm, data: pin.Data, q: np.ndarray, target: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """5-row task error and Jacobian: tip position, and stick axis alignment with ``axis``."""
    pin.computeJointJacobians(arm.model, data, q)
    pin.updateFramePlacements(arm.model, data)
    frame = data.oMf[arm.tip_frame_id]
    jac = pin.getFrameJacobian(arm.model, data, arm.tip_frame_id, pin.LOCAL_WORLD_ALIGNED)
    z = frame.rotation[:, 2]
    e_pos = target - frame.translation
    # rotation-vector error turning the stick axis z onto ``axis``; the rotation about z is free,
    # so keep the two angular-velocity components orthogonal to z
    e_rot = np.cross(z, axis)
    basis = np.linalg.svd(pin.skew(z))[0][:, :2]
    return np.concatenate([e_pos, basis.T @ e_rot]), np.vstack([jac[:3], basis.T @ jac[3:]])


def ik(arm: Arm, target_m: np.ndarray, q_init: np.ndarray, axis: np.ndarray = np.array([0.0, 0.0, -1.0]),
       nominal: np.ndarray | None = None, iterations: int = 300, tol_m: float = 1e-5, damping: float = 1e-3) -> np.ndarray:
    """Joint pose putting the stick tip at ``target_m`` with the stick along ``axis``.

    Raises
    ------
    ValueError
        If the target is not reached within ``tol_m`` (unreachable or at a joint limit).
    """
    data = arm.model.createData()
    q = np.array(q_init, dtype=float)
    nominal = NOMINAL_POSE_RAD if nominal is None else nominal
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    lo, hi = arm.lower_limits_rad, arm.upper_limits_rad
    err = np.inf
    for _ in range(iterations):
        e, j = _task(arm, data, q, np.asarray(target_m, dtype=float), axis)
        err = float(np.linalg.norm(e[:3])) + float(np.linalg.norm(e[3:]))
        if err < tol_m:
            break
        jjt = j @ j.T + damping**2 * np.eye(j.shape[0])
        jpinv = j.T @ np.linalg.inv(jjt)
        null = np.eye(q.size) - jpinv @ j
        dq = jpinv @ e + 0.1 * null @ (nominal - q)
        q = np.clip(q + dq, lo, hi)
    if err >= max(tol_m, 1e-4):
        raise ValueError(f"IK: tip target {np.round(target_m, 3).tolist()} m not reached (error {err:.3g}); "
                         "move the drum closer to the robot")
    return q


def tip_velocity_to_joint(arm: Arm, q: np.ndarray, velocity_m_s: np.ndarray) -> np.ndarray:
    """Joint velocity giving tip linear velocity ``velocity_m_s`` with the stick axis fixed."""
    data = arm.model.createData()
    _, j = _task(arm, data, q, np.zeros(3), np.array([0.0, 0.0, -1.0]))
    rhs = np.concatenate([velocity_m_s, np.zeros(j.shape[0] - 3)])
    return np.linalg.lstsq(j, rhs, rcond=None)[0]


@dataclass(frozen=True)
class Segment:
    """Quintic from (q0, v0, a0 = 0) at t0 to (q1, v1, a1 = 0) at t1."""

    t0: float
    t1: float
    q0: np.ndarray
    q1: np.ndarray
    v0: np.ndarray
    v1: np.ndarray

    def coefficients(self) -> np.ndarray:
        T = self.t1 - self.t0
        # boundary conditions p(0)=q0, p'(0)=v0, p''(0)=0, p(T)=q1, p'(T)=v1, p''(T)=0
        m = np.array([
            [T**3, T**4, T**5],
            [3 * T**2, 4 * T**3, 5 * T**4],
            [6 * T, 12 * T**2, 20 * T**3],
        ])
        rhs = np.vstack([self.q1 - self.q0 - self.v0 * T, self.v1 - self.v0, np.zeros_like(self.q0)])
        c345 = np.linalg.solve(m, rhs)
        return np.vstack([self.q0, self.v0, np.zeros_like(self.q0), c345])  # (6, 7): c0..c5


def sample(segments: list[Segment], ts_s: float, duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample piecewise quintics; holds the last pose after the last segment.

    Returns t (n,), q, qd, qdd (n, 7).
    """
    n = int(round(duration_s / ts_s))
    t = np.arange(n) * ts_s
    q = np.empty((n, segments[0].q0.size))
    qd = np.zeros_like(q)
    qdd = np.zeros_like(q)
    q[:] = segments[0].q0
    for seg in segments:
        c = seg.coefficients()
        mask = (t >= seg.t0 - 1e-12) & (t < seg.t1 - 1e-12)
        tau = (t[mask] - seg.t0)[:, None]
        q[mask] = sum(c[i] * tau**i for i in range(6))
        qd[mask] = sum(i * c[i] * tau ** (i - 1) for i in range(1, 6))
        qdd[mask] = sum(i * (i - 1) * c[i] * tau ** (i - 2) for i in range(2, 6))
        after = t >= seg.t1 - 1e-12
        q[after] = seg.q1
        qd[after] = 0.0 if np.allclose(seg.v1, 0) else seg.v1
        qdd[after] = 0.0
    return t, q, qd, qdd
