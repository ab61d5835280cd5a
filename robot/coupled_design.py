"""The Panda's side of the coupled design: the matrix data its joints are designed on, and the check
along the drumming task.

Each joint's SISO FRF is measured while the other joints are held by stiff motor-side loops; once
the seven tuned loops close together, joint j sees its effective plant with the other joints'
controllers closed. The loop closing itself is generic, :func:`fjrtune.solver.multiloop.design_coupled`;
here is what is about the arm:

- which matrix data applies to it (:func:`arm_matrix`: its labels name the joints 1..7), and which
  data its designs use (:func:`default_matrix`): the measured ``static_data/frf/matrix.csv`` when it
  exists, else the linearized arm's FRF matrix at poses of the drumming task (:func:`model_matrix`
  at :func:`design_poses`);
- its design band, from ``DESIGN_BAND_MIN_HZ``: the synthesis keeps the controller's zeros and
  poles inside the data it is given, and a closed loop has a slow pole next to a low controller
  zero, so starting the band at 0.5 Hz (3.1 rad/s) keeps fjrtune's modes faster than
  ``MIN_DECAY_1_S``;
- :func:`task_pole_radii`, a set of controllers checked on the linearized arm at poses along the
  whole task (drive delay included);
- scheduled joints (a :class:`~fjrtune.solver.scheduled.ScheduledController` on the joint's
  theta = M(q)[j, j]) frozen at each pose's theta: :func:`pose_thetas`, :func:`frozen_at`,
  :func:`scheduled_effective_frf` and :func:`check_frozen` on the matrix data, and
  :func:`task_pole_radii` on the linearized arm (:func:`fjrtune.robot._linearize.closed_loop_poles`
  freezes them at its pose).
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from fjrtune.solver import coupled
from fjrtune.solver.cancel import CancelToken
from fjrtune.solver.controller import Controller
from fjrtune.solver.frf import FRFData
from fjrtune.solver.frf_matrix import FRFMatrixConfig, FRFMatrixData
from fjrtune.solver.scheduled import ScheduledController
from fjrtune.solver.specs import Spec

from .params import N_JOINTS, RobotParams, load_params

DESIGN_BAND_MIN_HZ = 0.5
MIN_DECAY_1_S = 2.0
MATRIX_FILE = "matrix.csv"


class NoMatrixData(ValueError):
    """No matrix data applies to the arm (absent, or for other joints)."""


def _joint_of_label(label: str) -> int | None:
    m = re.fullmatch(r"(?:joint|j)?\s*(\d+)", label.strip(), flags=re.IGNORECASE)
    return int(m.group(1)) if m else None


def arm_matrix(matrix: FRFMatrixData) -> FRFMatrixData:
    """The arm's view of matrix data: its labels must name the joints 1..N_JOINTS (in any order,
    as ``3``, ``j3`` or ``joint3``); rows and columns put in joint order, labelled ``"1"``.. ``"7"``.

    Raises
    ------
    NoMatrixData
        When the data is for another number of joints or its labels name other joints.
    """
    where = f"FRF matrix file '{matrix.source}'" if matrix.source else "FRF matrix data"
    labels = list(matrix.labels)
    joints = [_joint_of_label(lab) for lab in labels]
    arm = list(range(1, N_JOINTS + 1))
    if len(labels) != N_JOINTS or sorted(j for j in joints if j is not None) != arm:
        shown = ", ".join(labels[:10]) + (", ..." if len(labels) > 10 else "")
        raise NoMatrixData(f"{where}: its {len(labels)} x {len(labels)} matrix has joints {shown}; the arm has "
                           f"joints 1..{N_JOINTS}, so no matrix data applies to it")
    order = [joints.index(j) for j in arm]
    configs = tuple(FRFMatrixConfig(c.name, c.freq_hz, c.response[:, order][:, :, order],
                                    None if c.theta is None else c.theta[order], c.pose) for c in matrix.configs)
    return FRFMatrixData(configs, tuple(str(j) for j in arm), matrix.metadata, matrix.source or "matrix data")


def task_poses(transition_s: float = 0.4, step_s: float = 0.05, params: RobotParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Poses of the drumming task's reference every ``step_s``: (t_s (P,), q (P, 7))."""
    from .drumming import plan_drumming
    from .drums import load_drums
    from .model import build_arm

    params = params or load_params()
    plan = plan_drumming(build_arm(params), load_drums(), transition_s, params.ts_s)
    k = np.arange(0, plan.t_s.size, max(1, int(round(step_s / params.ts_s))))
    return plan.t_s[k], plan.q[k]


def design_poses(params: RobotParams | None = None) -> dict[str, np.ndarray]:
    """The configurations of the model's matrix data: each drum's approach pose and the middle
    of each move between drums (seven poses spanning the task)."""
    from .drumming import LEAD_IN_S, BEAT_S, plan_drumming
    from .drums import load_drums
    from .model import build_arm

    params = params or load_params()
    transition = 0.4
    plan = plan_drumming(build_arm(params), load_drums(), transition, params.ts_s)
    poses = {}
    t = LEAD_IN_S
    for i in range(len(plan.strikes) // 2):
        if i:
            poses[f"move{i}{i + 1}"] = plan.q[int(round((t + 0.5 * transition) / params.ts_s))]
            t += transition
        poses[f"D{i + 1}"] = plan.q[int(round(t / params.ts_s))]
        t += 2 * BEAT_S
    return poses


def model_freq_hz() -> np.ndarray:
    """The lines of the bundled SISO measurements (200 lines 0.1-100 Hz, dense at the low end)."""
    from ._bundled import load_frf

    return load_frf(1).configs[0].freq_hz


def model_matrix(poses: Mapping[str, np.ndarray], freq_hz: np.ndarray | None = None,
                 params: RobotParams | None = None, source: str = "linearized arm") -> FRFMatrixData:
    """The linearized arm's FRF matrix G at each pose, by default on the lines of the bundled
    measurements (:func:`model_freq_hz`): :func:`.matrix_model.model_frf_matrix` without
    Coulomb friction, the plant :func:`.linearize.closed_loop_poles` closes. Rows and columns are
    the joints, labelled ``"1"``.. ``"7"``; each configuration has its pose."""
    from .matrix_model import model_frf_matrix
    from .model import build_arm

    params = params or load_params()
    freq_hz = model_freq_hz() if freq_hz is None else np.asarray(freq_hz, dtype=float)
    arm = build_arm(params)
    configs = tuple(FRFMatrixConfig(name, freq_hz, model_frf_matrix(arm, params, q, freq_hz, coulomb=False)[:, :N_JOINTS],
                                    pose=np.asarray(q, float)) for name, q in poses.items())
    return FRFMatrixData(configs, tuple(str(j) for j in range(1, N_JOINTS + 1)),
                         {"units": "rad/Nm", "ts_s": repr(params.ts_s)}, source)


def matrix_path() -> Path:
    """Where the measured matrix is bundled: ``static_data/frf/matrix.csv``."""
    return Path(str(resources.files("fjrtune.static_data") / "frf" / MATRIX_FILE))


def default_matrix() -> FRFMatrixData:
    """The matrix data the robot's designs use (its ``source`` says where it comes from).

    The measured ``static_data/frf/matrix.csv`` when it is there, else the linearized arm at
    :func:`design_poses`; in joint order either way (:func:`arm_matrix`).

    Raises
    ------
    NoMatrixData
        When the bundled file's labels are not the arm's joints.
    """
    path = matrix_path()
    if path.exists():
        return arm_matrix(FRFMatrixData.from_csv(path))
    return model_matrix(design_poses(), source="linearized arm at the drumming task's poses")


def pose_thetas(matrix: FRFMatrixData, params: RobotParams | None = None) -> np.ndarray:
    """Each configuration's theta per joint, M(q)[j, j] (kg m^2): (P, n), from the data's theta
    columns, or from the configuration's pose with the arm's mass matrix where it has none.

    Raises
    ------
    ValueError
        For a configuration with neither (a scheduled joint cannot be frozen there).
    """
    from .model import build_arm, mass_matrix

    out = np.empty((len(matrix.configs), matrix.size))
    arm = data = None
    for i, cfg in enumerate(matrix.configs):
        if cfg.theta is not None:
            out[i] = cfg.theta
        elif cfg.pose is not None:
            if arm is None:
                arm = build_arm(params or load_params())
                data = arm.model.createData()
            out[i] = np.diag(mass_matrix(arm, data, cfg.pose))
        else:
            raise ValueError(f"FRF matrix configuration '{cfg.name}' has neither a theta nor a pose: a scheduled "
                             "joint cannot be frozen there")
    return out


def frozen_at(controllers: Mapping[int, Controller | ScheduledController], theta: np.ndarray) -> dict[int, Controller]:
    """Each joint's controller at one pose: a scheduled one frozen at ``theta[j - 1]`` clamped to its
    verified range (what the drive runs there, :class:`.drives.ScheduledDrives`), a fixed one as it is
    (:func:`fjrtune.solver.multiloop.frozen_controllers`)."""
    from fjrtune.solver.multiloop import frozen_controllers

    return frozen_controllers(controllers, theta)


def check_frozen(matrix: FRFMatrixData, controllers: Mapping[int, Controller | ScheduledController],
                 specs: Sequence[Spec | None] | None = None, cancel: CancelToken | None = None) -> coupled.CoupledCheck:
    """:func:`fjrtune.solver.multiloop.check_controllers` with every scheduled joint frozen at each
    configuration's theta of the arm (:func:`pose_thetas`: the data's theta columns, or M(q)[j, j]
    of the configuration's pose): each configuration is checked with the controllers the drives
    run at its pose."""
    from fjrtune.solver.multiloop import check_controllers

    if not any(isinstance(c, ScheduledController) for c in controllers.values()):
        return check_controllers(matrix, controllers, specs, cancel)
    return check_controllers(matrix, controllers, specs, cancel, thetas=pose_thetas(matrix))


def stable_together(matrix: FRFMatrixData, controllers: Mapping[int, Controller | ScheduledController]) -> list[bool]:
    """Per configuration, whether all loops closed together are stable (the generalized Nyquist
    test alone), scheduled joints frozen at its theta."""
    thetas = pose_thetas(matrix)
    n = matrix.size
    out = []
    for cfg, theta in zip(matrix.configs, thetas):
        frozen = frozen_at(controllers, theta)
        out.append(coupled.closed_loop_stability(cfg.freq_hz, cfg.response, [frozen[j] for j in range(1, n + 1)]).stable)
    return out


def scheduled_effective_frf(matrix: FRFMatrixData, joint: int, controllers: Mapping[int, Controller | ScheduledController],
                            f_min_hz: float = DESIGN_BAND_MIN_HZ, ts_s: float | None = None) -> FRFData:
    """Joint ``joint``'s effective plant on every configuration (the other loops closed, scheduled
    ones frozen at the configuration's theta), its ``theta`` the joint's own M(q)[j, j] of the
    configuration's pose: the scheduling value the drive computes, not the effective plant's
    rigid-body inertia that :func:`fjrtune.solver.multiloop.effective_frf` records."""
    from fjrtune.solver.multiloop import effective_frf

    thetas = pose_thetas(matrix)
    n = matrix.size
    c = []
    for cfg, theta in zip(matrix.configs, thetas):
        frozen = frozen_at(controllers, theta)
        w = 2 * np.pi * np.asarray(cfg.freq_hz, dtype=float)
        c.append(np.stack([frozen[j].evaluate(w) if j in frozen else np.zeros(w.size, complex)
                           for j in range(1, n + 1)], axis=1))
    eff = effective_frf(matrix, joint, c, f_min_hz, ts_s)
    metadata = dict(eff.metadata) | {"theta": f"reflected link inertia M(q)[{joint},{joint}] of the pose in kg m^2"}
    return FRFData.from_arrays([cf.freq_hz for cf in eff.configs], [cf.response for cf in eff.configs],
                               names=[cf.name for cf in eff.configs], thetas=[float(t) for t in thetas[:, joint - 1]],
                               metadata=metadata, source=eff.source)


def task_pole_radii(controllers: Mapping[int, Controller | ScheduledController], transition_s: float = 0.4, step_s: float = 0.05,
                    params: RobotParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Largest closed-loop pole radius of the linearized arm at poses along the drumming task.

    :func:`fjrtune.robot._linearize.closed_loop_poles` (drive delay and gravity compensation
    included, no Coulomb friction) at the task's reference every ``step_s``.

    Returns
    -------
    t_s : ndarray (P,)
    radius : ndarray (P,)
        max |z| of the closed-loop poles; <= exp(-MIN_DECAY_1_S ts) ~ 0.998 means every mode decays
        at MIN_DECAY_1_S or faster. A scheduled joint is frozen at each pose's M(q)[j, j].
    """
    params = params or load_params()
    t, q = task_poses(transition_s, step_s, params)
    return t, pose_pole_radii(controllers, q, params)


def pose_pole_radii(controllers: Mapping[int, Controller | ScheduledController], q: np.ndarray,
                    params: RobotParams | None = None) -> np.ndarray:
    """:func:`task_pole_radii` at the given poses ``q`` (P, 7): the largest closed-loop pole radius
    of the linearized arm at each."""
    from .drumming import link_drives
    from ._linearize import closed_loop_poles
    from .model import build_arm

    params = params or load_params()
    arm = build_arm(params)
    bank = link_drives(controllers)
    return np.array([np.max(np.abs(closed_loop_poles(arm, params, qk, bank))) for qk in np.atleast_2d(q)])