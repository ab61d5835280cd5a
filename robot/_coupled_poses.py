"""The poses of a coupled measurement: spread over the drumming task's workspace by link inertia."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .measurement import LIMIT_MARGIN, MIN_TIP_HEIGHT_M
from .model import Arm
from .params import N_JOINTS

N = N_JOINTS
# Candidate poses: the drumming task's joint-space box widened by this much on each side (rad).
WORKSPACE_MARGIN_RAD = 0.3
MAX_CONFIGS = 64


def drumming_workspace(arm: Arm, margin_rad: float = WORKSPACE_MARGIN_RAD) -> tuple[np.ndarray, np.ndarray]:
    """Joint-space box of the drumming task (both transition speeds), widened by ``margin_rad``,
    inside the joint limits (a margin away from them)."""
    from .drumming import plan_drumming
    from .drums import load_drums

    plan = plan_drumming(arm, load_drums(), 1.0, 0.01)
    lo, hi = arm.lower_limits_rad, arm.upper_limits_rad
    span = hi - lo
    lo, hi = lo + LIMIT_MARGIN * span, hi - LIMIT_MARGIN * span
    return np.maximum(plan.q.min(axis=0) - margin_rad, lo), np.minimum(plan.q.max(axis=0) + margin_rad, hi)


def choose_coupled_configurations(arm: Arm, n_configs: int, seed: int = 0, n_samples: int = 3000) -> np.ndarray:
    """``n_configs`` poses spreading the link inertias of joints 1-3 over the drumming workspace.

    Candidates are drawn uniformly inside :func:`drumming_workspace` (stick tip above
    :data:`.measurement.MIN_TIP_HEIGHT_M`); in the space of (log M11, log M22, log M33), each
    axis scaled to unit range, the candidate of smallest M11 comes first and each next one is
    the candidate farthest from those already chosen (maximin), which takes the corners of the
    inertia range first. Returned sorted by M11, shape (n_configs, 7).
    """
    if isinstance(n_configs, bool) or int(n_configs) != n_configs or not 1 <= n_configs <= MAX_CONFIGS:
        raise ValueError(f"number of configurations {n_configs!r} must be an integer 1..{MAX_CONFIGS}")
    rng = np.random.default_rng(seed)
    lo, hi = drumming_workspace(arm)
    data = arm.model.createData()
    poses, inertia = [], []
    for q in lo + (hi - lo) * rng.random((n_samples, N)):
        pin.framesForwardKinematics(arm.model, data, q)
        if data.oMf[arm.tip_frame_id].translation[2] < MIN_TIP_HEIGHT_M:
            continue
        poses.append(q)
        inertia.append(pin.crba(arm.model, data, q).diagonal()[:3])
    poses_a = np.array(poses)
    x = np.log(np.array(inertia))
    x = (x - x.min(axis=0)) / np.maximum(np.ptp(x, axis=0), 1e-12)
    chosen = [int(np.argmin(x[:, 0]))]
    dist = np.linalg.norm(x - x[chosen[0]], axis=1)
    for _ in range(int(n_configs) - 1):
        pick = int(np.argmax(dist))
        chosen.append(pick)
        dist = np.minimum(dist, np.linalg.norm(x - x[pick], axis=1))
    chosen.sort(key=lambda i: x[i, 0])
    return poses_a[chosen]

