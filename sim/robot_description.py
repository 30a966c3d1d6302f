"""The simulated eye robot's description: URDF text, trocar point and tool frames, as a device serves them.

A 5-DOF robot like the JHU Steady-Hand Eye Robot: a Cartesian XYZ stage carrying a roll (about world X)
and a tilt (about world Y) stage, whose common centre holds a straight needle shaft. The shaft ends in an
elbow where the needle bends by `bend_deg` towards the horizontal; the tip segment beyond it is
`tip_length_m` long. At the zero configuration the shaft passes through the trocar and the tip hovers
`home_tip_height_m` above the retina near the view centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rvc_bt.model.eye import EyeGeometry, Vec3

TIP_FRAME = "needle_tip"
ELBOW_FRAME = "needle_elbow"
SHAFT_FRAME = "needle_shaft"
JOINT_NAMES = ("stage_x", "stage_y", "stage_z", "roll", "tilt")


@dataclass(frozen=True)
class NeedleRobotSpec:
    """Geometry and limits of the simulated robot and its needle (SI units)."""

    eye: EyeGeometry = field(default_factory=EyeGeometry)
    shaft_length_m: float = 30e-3
    tip_length_m: float = 1.0e-3
    shaft_pitch_deg: float = 70.0
    bend_deg: float = 45.0
    home_tip_height_m: float = 1.5e-3
    linear_travel_m: float = 20e-3
    angular_travel_rad: float = 0.5
    linear_speed_limit_m_s: float = 5e-3
    angular_speed_limit_rad_s: float = 0.3
    linear_accel_limit_m_s2: float = 40e-3
    angular_accel_limit_rad_s2: float = 3.0

    @property
    def shaft_direction(self) -> Vec3:
        """Unit vector from holder to elbow at the zero configuration."""
        pitch = math.radians(self.shaft_pitch_deg)
        return np.array([math.cos(pitch), 0.0, -math.sin(pitch)])

    @property
    def tip_direction(self) -> Vec3:
        """Unit vector from elbow to tip at the zero configuration."""
        pitch = math.radians(self.shaft_pitch_deg - self.bend_deg)
        return np.array([math.cos(pitch), 0.0, -math.sin(pitch)])

    def home_points_m(self) -> tuple[Vec3, Vec3, Vec3]:
        """Holder, elbow and tip positions at q = 0 with the shaft through the trocar."""
        trocar = self.eye.trocar_m
        d_shaft, d_tip = self.shaft_direction, self.tip_direction
        elbow_z = self.home_tip_height_m - self.tip_length_m * d_tip[2]
        along = (trocar[2] - elbow_z) / -d_shaft[2]
        elbow = trocar + along * d_shaft
        holder = elbow - self.shaft_length_m * d_shaft
        return holder, elbow, elbow + self.tip_length_m * d_tip


def _limit(lower: float, upper: float, velocity: float) -> str:
    return f'<limit lower="{lower:.9g}" upper="{upper:.9g}" velocity="{velocity:.9g}" effort="10"/>'


def build_urdf(spec: NeedleRobotSpec | None = None) -> str:
    """Return the robot's URDF text (joint accelerations are served beside it: URDF has no field)."""
    spec = spec or NeedleRobotSpec()
    holder, _, _ = spec.home_points_m()
    lin = _limit(-spec.linear_travel_m, spec.linear_travel_m, spec.linear_speed_limit_m_s)
    ang = _limit(-spec.angular_travel_rad, spec.angular_travel_rad, spec.angular_speed_limit_rad_s)
    pitch = math.radians(spec.shaft_pitch_deg)
    bend = math.radians(spec.bend_deg)
    hx, hy, hz = (f"{v:.9g}" for v in holder)
    link = '<link name="{0}"><inertial><mass value="0.1"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial></link>'  # noqa: E501
    return f"""<?xml version="1.0"?>
<robot name="rvc_eye_robot">
  <link name="world"/>
  {link.format("stage_x_link")}
  {link.format("stage_y_link")}
  {link.format("stage_z_link")}
  {link.format("roll_link")}
  {link.format("tilt_link")}
  <link name="{SHAFT_FRAME}"/>
  <link name="{ELBOW_FRAME}"/>
  <link name="{TIP_FRAME}"/>
  <joint name="stage_x" type="prismatic"><parent link="world"/><child link="stage_x_link"/>
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/>{lin}</joint>
  <joint name="stage_y" type="prismatic"><parent link="stage_x_link"/><child link="stage_y_link"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/>{lin}</joint>
  <joint name="stage_z" type="prismatic"><parent link="stage_y_link"/><child link="stage_z_link"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/>{lin}</joint>
  <joint name="roll" type="revolute"><parent link="stage_z_link"/><child link="roll_link"/>
    <origin xyz="{hx} {hy} {hz}"/><axis xyz="1 0 0"/>{ang}</joint>
  <joint name="tilt" type="revolute"><parent link="roll_link"/><child link="tilt_link"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/>{ang}</joint>
  <joint name="shaft_mount" type="fixed"><parent link="tilt_link"/><child link="{SHAFT_FRAME}"/>
    <origin xyz="0 0 0" rpy="0 {pitch:.12g} 0"/></joint>
  <joint name="elbow_mount" type="fixed"><parent link="{SHAFT_FRAME}"/><child link="{ELBOW_FRAME}"/>
    <origin xyz="{spec.shaft_length_m:.9g} 0 0" rpy="0 {-bend:.12g} 0"/></joint>
  <joint name="tip_mount" type="fixed"><parent link="{ELBOW_FRAME}"/><child link="{TIP_FRAME}"/>
    <origin xyz="{spec.tip_length_m:.9g} 0 0"/></joint>
</robot>
"""


def acceleration_limits(spec: NeedleRobotSpec | None = None) -> list[float]:
    """Per-joint acceleration limits in SI units, in `JOINT_NAMES` order."""
    spec = spec or NeedleRobotSpec()
    return [spec.linear_accel_limit_m_s2] * 3 + [spec.angular_accel_limit_rad_s2] * 2
