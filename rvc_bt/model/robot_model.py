"""Pinocchio model of a needle-holding robot built from its served description.

Gives the controller what it needs per tick: tip, elbow and shaft poses, their Jacobians, and limits.
Not the place for control logic (rvc_bt/control) or for the device's integration (sim/).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from rvc_bt.errors import RobotModelError
from rvc_bt.model.description import RobotDescription

Array = NDArray[np.float64]


@dataclass(frozen=True)
class NeedlePose:
    """Where the needle is at one configuration (no Jacobians), world frame, metres: what a device needs."""

    tip_m: Array
    elbow_m: Array
    shaft_origin_m: Array
    shaft_axis: Array


@dataclass(frozen=True)
class Kinematics(NeedlePose):
    """The needle's pose at one configuration with the tip axis and the Jacobians the controller needs."""

    tip_axis: Array
    tip_jacobian: Array  # 3 x nv, linear velocity of the tip
    tip_axis_jacobian: Array  # 3 x nv, d(tip_axis)/dq
    shaft_jacobian: Array  # 6 x nv at the shaft origin, LOCAL_WORLD_ALIGNED (linear; angular)


class RobotModel:
    """A Pinocchio model with the tool frames resolved and limits checked once at construction."""

    def __init__(self, description: RobotDescription) -> None:
        try:
            self.model = pin.buildModelFromXML(description.urdf)
        except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError on bad XML
            raise RobotModelError(f"robot description: URDF does not parse: {exc}") from exc
        if self.model.nq != self.model.nv:
            raise RobotModelError(
                f"robot description: only prismatic/revolute joints are supported (nq={self.model.nq}, "
                f"nv={self.model.nv}); continuous joints need a bounded revolute joint instead"
            )
        self.data = self.model.createData()
        self.description = description
        self.trocar_m = np.asarray(description.trocar_m, dtype=float)
        self._frame_ids: dict[str, int] = {}
        for role, name in (("tip", description.frames.tip), ("elbow", description.frames.elbow),
                           ("shaft", description.frames.shaft)):
            if not self.model.existFrame(name):
                known = ", ".join(f.name for f in self.model.frames)
                raise RobotModelError(f"robot description: {role} frame {name!r} is not in the URDF (frames: {known})")
            self._frame_ids[role] = self.model.getFrameId(name)
        self.nq = int(self.model.nq)
        self.q_lower = np.array(self.model.lowerPositionLimit, dtype=float)
        self.q_upper = np.array(self.model.upperPositionLimit, dtype=float)
        self.v_limit = np.array(self.model.velocityLimit, dtype=float)
        if not (np.all(np.isfinite(self.q_lower)) and np.all(np.isfinite(self.q_upper))):
            raise RobotModelError("robot description: every joint needs finite position limits")
        if np.any(self.v_limit <= 0) or not np.all(np.isfinite(self.v_limit)):
            raise RobotModelError(f"robot description: every joint needs a positive velocity limit, got {self.v_limit}")
        if description.accel_limits:
            if len(description.accel_limits) != self.nq:
                raise RobotModelError(
                    f"robot description: {len(description.accel_limits)} acceleration limits for {self.nq} joints"
                )
            self.a_limit = np.array(description.accel_limits, dtype=float)
        else:
            self.a_limit = 10.0 * self.v_limit
        self.joint_names = [str(n) for n in self.model.names[1:]]

    def neutral(self) -> Array:
        """The zero configuration (all joints at 0)."""
        return np.array(pin.neutral(self.model), dtype=float)

    def kinematics(self, q: Array) -> Kinematics:
        """Forward kinematics and Jacobians of the tool frames at q (one Pinocchio pass)."""
        q = np.ascontiguousarray(q, dtype=float)
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        tip_id, shaft_id, elbow_id = self._frame_ids["tip"], self._frame_ids["shaft"], self._frame_ids["elbow"]
        tip = data.oMf[tip_id]
        shaft = data.oMf[shaft_id]
        j_tip = pin.getFrameJacobian(model, data, tip_id, pin.LOCAL_WORLD_ALIGNED)
        j_shaft = pin.getFrameJacobian(model, data, shaft_id, pin.LOCAL_WORLD_ALIGNED)
        tip_axis = np.array(tip.rotation[:, 0])
        # d(axis)/dt = omega x axis = -[axis]x omega
        axis_jac = -pin.skew(tip_axis) @ j_tip[3:6, :]
        return Kinematics(
            tip_m=np.array(tip.translation),
            tip_axis=tip_axis,
            elbow_m=np.array(data.oMf[elbow_id].translation),
            shaft_origin_m=np.array(shaft.translation),
            shaft_axis=np.array(shaft.rotation[:, 0]),
            tip_jacobian=np.array(j_tip[0:3, :]),
            tip_axis_jacobian=np.array(axis_jac),
            shaft_jacobian=np.array(j_shaft),
        )

    def needle_pose(self, q: Array) -> NeedlePose:
        """The tool frames' positions at q without the Jacobians `kinematics` adds (a third of its cost)."""
        q = np.ascontiguousarray(q, dtype=float)
        model, data = self.model, self.data
        pin.framesForwardKinematics(model, data, q)
        shaft = data.oMf[self._frame_ids["shaft"]]
        return NeedlePose(tip_m=np.array(data.oMf[self._frame_ids["tip"]].translation),
                          elbow_m=np.array(data.oMf[self._frame_ids["elbow"]].translation),
                          shaft_origin_m=np.array(shaft.translation), shaft_axis=np.array(shaft.rotation[:, 0]))

    def rcm_error(self, kin: NeedlePose) -> Array:
        """Vector from the shaft line's closest point to the trocar (zero when the RCM holds)."""
        offset = self.trocar_m - kin.shaft_origin_m
        return offset - kin.shaft_axis * float(kin.shaft_axis @ offset)

    def rcm_jacobian(self, kin: Kinematics) -> Array:
        """d(rcm_error)/dq: minus the perpendicular velocity of the shaft point nearest the trocar.

        The last term (the error vector swinging with the axis) vanishes when the RCM holds exactly.
        """
        axis = kin.shaft_axis
        error = self.rcm_error(kin)
        lever = axis * float(axis @ (self.trocar_m - kin.shaft_origin_m))
        j_lin, j_ang = kin.shaft_jacobian[0:3, :], kin.shaft_jacobian[3:6, :]
        j_point = j_lin - pin.skew(lever) @ j_ang
        projector = np.eye(3) - np.outer(axis, axis)
        return np.asarray(-projector @ j_point - np.outer(axis, np.cross(axis, error)) @ j_ang)
