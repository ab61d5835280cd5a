"""The Panda arm model: example-robot-data's Panda reduced to its 7 arm joints, with a drumstick.

The rigid link side (Pinocchio ``model``) and its visual and collision geometry, which the
dashboard's 3D view and the HTML replay draw, so that display and simulator share one model.
The joint flexibility and the motors are in :mod:`fjrtune.robot._simulator`. Keep the Pinocchio ``model`` and its ``data`` apart: create one
``data`` per user with ``arm.model.createData()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import coal  # pinocchio's collision library (a dependency of pin): the geometry GeometryObject holds
import numpy as np
import pinocchio as pin

from .params import N_JOINTS, RobotParams

TIP_FRAME = "stick_tip"
GRIP_FRAME = "panda_hand_tcp"
STICK_GEOMETRY = "drumstick"
# RGBA (0..1) of the drumstick's geometry: wood, so it stands out from the Panda's white links.
STICK_COLOR = np.array([0.55, 0.35, 0.17, 1.0])


@dataclass(frozen=True)
class Arm:
    """The rigid 7-joint arm with its drumstick, and its geometry for display.

    Attributes
    ----------
    model : pinocchio.Model
        7 revolute joints (``nq == nv == 7``), fingers locked closed, drumstick inertia included.
    tip_frame_id : int
        Frame at the drumstick's tip.
    visual_model : pinocchio.GeometryModel
        The Panda's visual meshes (``.dae``) on ``model``'s joints, plus the drumstick
        (``STICK_GEOMETRY``, a cylinder from ``panda_hand_tcp`` to the tip).
    collision_model : pinocchio.GeometryModel
        The Panda's collision meshes (small ``.stl`` files and finger boxes), plus the same
        drumstick cylinder. Not used for contact (the drums touch the tip only): the standalone
        replay draws these because the visual meshes are about 10 MB.
    """

    model: pin.Model
    tip_frame_id: int
    visual_model: pin.GeometryModel
    collision_model: pin.GeometryModel

    @property
    def lower_limits_rad(self) -> np.ndarray:
        return np.array(self.model.lowerPositionLimit)

    @property
    def upper_limits_rad(self) -> np.ndarray:
        return np.array(self.model.upperPositionLimit)


@lru_cache(maxsize=1)
def _panda_models() -> tuple[pin.Model, pin.GeometryModel, pin.GeometryModel]:
    """The reduced Panda and its visual and collision geometry, loaded once per process.

    example_robot_data parses the URDF and every mesh (slow: most of a second); ``build_arm`` copies these.
    """
    import example_robot_data

    robot = example_robot_data.load("panda")
    full = robot.model
    lock = [full.getJointId(name) for name in ("panda_finger_joint1", "panda_finger_joint2")]
    # fingers locked at the neutral (closed) opening: the gripper holds the stick
    model, (visual, collision) = pin.buildReducedModel(
        full, [robot.visual_model, robot.collision_model], lock, pin.neutral(full)
    )
    return model, visual, collision


def _stick_geometry(model: pin.Model, placement: pin.SE3, params: RobotParams) -> pin.GeometryObject:
    """The drumstick as a cylinder on the gripper's joint (coal's cylinder is centred, axis z)."""
    grip = model.frames[model.getFrameId(GRIP_FRAME)]
    cylinder = coal.Cylinder(params.stick_radius_m, params.stick_length_m)
    geom = pin.GeometryObject(STICK_GEOMETRY, grip.parentJoint, grip.parentFrame, placement, cylinder)
    geom.meshColor = STICK_COLOR.copy()
    return geom


def build_arm(params: RobotParams) -> Arm:
    """The reduced Panda with the drumstick of ``params`` attached at the gripper.

    The stick is a uniform rod along the tool z axis starting at ``panda_hand_tcp``; its
    inertia is appended to joint 7's body, a frame ``stick_tip`` marks its end, and a cylinder
    ``STICK_GEOMETRY`` of the same length and radius at the same placement is added to both
    geometry models, so that what is drawn is what is simulated.

    Parameters
    ----------
    params : RobotParams
        Only the drumstick's mass, length and radius are used.

    Returns
    -------
    Arm
        A fresh model and geometry (the shared example-robot-data load is cached, so this
        takes tens of microseconds).
    """
    base, visual, collision = _panda_models()
    model = pin.Model(base)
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
    # copies, so that adding the stick leaves the cached models as loaded (mesh data is shared)
    visual, collision = visual.copy(), collision.copy()
    for geometry in (visual, collision):
        geometry.addGeometryObject(_stick_geometry(model, centre, params))
    return Arm(model=model, tip_frame_id=tip_id, visual_model=visual, collision_model=collision)


def mass_matrix(arm: Arm, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """Link-side joint-space inertia M(q), full symmetric (7, 7)."""
    m = pin.crba(arm.model, data, np.asarray(q, dtype=float)).copy()
    return np.triu(m) + np.triu(m, 1).T


def reflected_inertia(arm: Arm, data: pin.Data, q: np.ndarray, joint: int) -> float:
    """The link inertia seen by ``joint`` (1-based) with the other joints locked: M(q)[j, j].

    This is the ``theta`` stored with each measured configuration.
    """
    return float(mass_matrix(arm, data, q)[joint - 1, joint - 1])


def reflected_inertias(arm: Arm, q: np.ndarray) -> np.ndarray:
    """Every joint's M(q)[j, j] at each pose of a trajectory: (n, 7) link angles -> (n, 7).

    The scheduling values theta along the trajectory (:func:`reflected_inertia` per pose).
    """
    data = arm.model.createData()
    # the diagonal of CRBA's upper triangle, one pose after the other (Pinocchio takes one pose)
    return np.array([np.diag(pin.crba(arm.model, data, np.asarray(qk, dtype=float))) for qk in np.atleast_2d(q)])


def gravity_torque(arm: Arm, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """g(q), the link-side gravity torque (Nm)."""
    return pin.computeGeneralizedGravity(arm.model, data, np.asarray(q, dtype=float)).copy()


def tip_position(arm: Arm, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """World position of the drumstick tip (m)."""
    pin.framesForwardKinematics(arm.model, data, np.asarray(q, dtype=float))
    return data.oMf[arm.tip_frame_id].translation.copy()
