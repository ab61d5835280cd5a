"""The Panda arm model: example-robot-data's Panda reduced to its 7 arm joints, with a drumstick.

The rigid link side only (Pinocchio ``model``); the joint flexibility and the motors are in
:mod:`fjrtune.robot.simulator`. Keep the Pinocchio ``model`` and its ``data`` apart: create one
``data`` per user with ``arm.model.createData()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin

from .params import N_JOINTS, RobotParams

TIP_FRAME = "stick_tip"
GRIP_FRAME = "panda_hand_tcp"


@dataclass(frozen=True)
class Arm:
    """The rigid 7-joint arm with its drumstick.

    Attributes
    ----------
    model : pinocchio.Model
        7 revolute joints (``nq == nv == 7``), fingers locked closed, drumstick inertia included.
    tip_frame_id : int
        Frame at the drumstick's tip.
    """

    model: pin.Model
    tip_frame_id: int

    @property
    def lower_limits_rad(self) -> np.ndarray:
        return np.array(self.model.lowerPositionLimit)

    @property
    def upper_limits_rad(self) -> np.ndarray:
        return np.array(self.model.upperPositionLimit)


@lru_cache(maxsize=1)
def _panda_model() -> pin.Model:
    import example_robot_data

    robot = example_robot_data.load("panda")
    full = robot.model
    lock = [full.getJointId(name) for name in ("panda_finger_joint1", "panda_finger_joint2")]
    return pin.buildReducedModel(full, lock, pin.neutral(full))


def build_arm(params: RobotParams) -> Arm:
    """The reduced Panda with the drumstick of ``params`` attached at the gripper.

    The stick is a uniform rod along the tool z axis starting at ``panda_hand_tcp``; its
    inertia is appended to joint 7's body and a frame ``stick_tip`` marks its end.
    """
    model = pin.Model(_panda_model())
    if model.nq != N_JOINTS:
        raise ValueError(f"reduced Panda has {model.nq} joints, expected {N_JOINTS}")
    grip = model.frames[model.getFrameId(GRIP_FRAME)]
    length, mass, radius = params.stick_length_m, params.stick_mass_kg, params.stick_radius_m
    centre = grip.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, length / 2]))
    transverse = mass * length**2 / 12 + mass * radius**2 / 4
    inertia = pin.Inertia(mass, np.zeros(3), np.diag([transverse, transverse, mass * radius**2 / 2]))
    model.appendBodyToJoint(grip.parentJoint, inertia, centre)
    tip = grip.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, length]))
    frame = pin.Frame(TIP_FRAME, grip.parentJoint, grip.parentFrame, tip, pin.FrameType.OP_FRAME)
    tip_id = model.addFrame(frame)
    return Arm(model=model, tip_frame_id=tip_id)


def mass_matrix(arm: Arm, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """Link-side joint-space inertia M(q), full symmetric (7, 7)."""
    m = pin.crba(arm.model, data, np.asarray(q, dtype=float)).copy()
    return np.triu(m) + np.triu(m, 1).T


def reflected_inertia(arm: Arm, data: pin.Data, q: np.ndarray, joint: int) -> float:
    """The link inertia seen by ``joint`` (1-based) with the other joints locked: M(q)[j, j].

    This is the ``theta`` stored with each measured configuration.
    """
    return float(mass_matrix(arm, data, q)[joint - 1, joint - 1])


def gravity_torque(arm: Arm, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """g(q), the link-side gravity torque (Nm)."""
    return pin.computeGeneralizedGravity(arm.model, data, np.asarray(q, dtype=float)).copy()


def tip_position(arm: Arm, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """World position of the drumstick tip (m)."""
    pin.framesForwardKinematics(arm.model, data, np.asarray(q, dtype=float))
    return data.oMf[arm.tip_frame_id].translation.copy()
