"""robot_state_publisher's computation: the URDF's joints as transforms, parent link to child
link, the way ROS2's ``robot_state_publisher`` publishes them.

- every fixed joint once, as a static transform (``tf_static``);
- every moving joint (revolute, continuous, prismatic, and mimic joints through their
  multiplier and offset) from a joint state, as one transform each (``tf``): the joint's
  origin, then its motion about (or along) its axis.

Frames are the URDF's link names as they are (a ``prefix`` the xacro applied is part of
them), so the tree is the URDF's: ``world`` or ``base_link`` at its root, as the file says.
Pure Python (no numpy): a few quaternion products per joint, far from the 1 kHz loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plem_runtime.bus import messages as m
from plem_runtime.description.urdf_model import RobotModel

Quat = tuple[float, float, float, float]  # x, y, z, w (ROS order)


def rpy_quaternion(roll: float, pitch: float, yaw: float) -> Quat:
    """URDF's rpy (fixed axes X, Y, Z) as a quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def multiply(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def rotate(q: Quat, v: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, z, w = q
    vx, vy, vz = v
    # v + 2 w (q x v) + 2 q x (q x v)
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (vx + 2 * (w * cx + dx), vy + 2 * (w * cy + dy), vz + 2 * (w * cz + dz))


@dataclass(frozen=True)
class _Moving:
    name: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    origin: Quat
    axis: tuple[float, float, float]  # unit
    prismatic: bool
    source: str  # the joint whose position drives it (itself, or the mimicked one)
    multiplier: float
    offset: float


class RobotStateModel:
    """The transforms of one URDF."""

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        self.static: list[m.Transform] = []
        self.moving: list[_Moving] = []
        for joint in model.joints.values():
            origin = rpy_quaternion(*joint.rpy)
            if joint.type == "fixed":
                self.static.append(m.Transform(parent=joint.parent, child=joint.child,
                                               translation=tuple(joint.xyz), rotation=origin))
                continue
            if joint.type not in ("revolute", "continuous", "prismatic"):
                continue  # floating and planar: not driven by a joint state
            norm = math.sqrt(sum(a * a for a in joint.axis)) or 1.0
            self.moving.append(_Moving(
                name=joint.name, parent=joint.parent, child=joint.child, xyz=tuple(joint.xyz),
                origin=origin, axis=tuple(a / norm for a in joint.axis),
                prismatic=joint.type == "prismatic", source=joint.mimic or joint.name,
                multiplier=joint.mimic_multiplier if joint.mimic else 1.0,
                offset=joint.mimic_offset if joint.mimic else 0.0))

    @property
    def moving_joints(self) -> list[str]:
        return [j.name for j in self.moving]

    def transforms(self, positions: dict[str, float]) -> list[m.Transform]:
        """The moving joints' transforms at ``positions`` (joint name -> rad or m); a joint
        missing from them is left out (as robot_state_publisher does)."""
        out = []
        for j in self.moving:
            q = positions.get(j.source)
            if q is None:
                continue
            q = j.multiplier * q + j.offset
            if j.prismatic:
                shift = rotate(j.origin, tuple(a * q for a in j.axis))
                out.append(m.Transform(parent=j.parent, child=j.child,
                                       translation=tuple(a + b for a, b in zip(j.xyz, shift)),
                                       rotation=j.origin))
                continue
            s = math.sin(q / 2)
            turn = (j.axis[0] * s, j.axis[1] * s, j.axis[2] * s, math.cos(q / 2))
            out.append(m.Transform(parent=j.parent, child=j.child, translation=j.xyz,
                                   rotation=multiply(j.origin, turn)))
        return out
