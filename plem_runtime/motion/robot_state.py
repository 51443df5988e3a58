"""robot_state_publisher's computation: the URDF's joints as transforms, parent link to child
link, the way ROS2's ``robot_state_publisher`` publishes them.

- every fixed joint once, as a static transform (``tf_static``);
- every moving joint (revolute, continuous, prismatic, and mimic joints through their
  multiplier and offset) from a joint state, as one transform each (``tf``): the joint's
  origin, then its motion about (or along) its axis.

A mimic of a mimic follows the joint that moves in the end, its multiplier and offset
composed (as MoveIt resolves it; ROS2's robot_state_publisher resolves one only when the
names sort the right way). A mimic joint whose chain ends at no joint, at a fixed joint or in
a cycle is left out (the validator's PLEM216). A joint whose position is not finite (a NaN
in a joint state, a multiplier that overflows) is left out of that message alone, with the
reason in :attr:`RobotStateModel.left_out`: the other joints' transforms are still sent.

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
        self._last_positions: dict[str, float] | None = None
        self._last_out: list[m.Transform] = []
        #: joint -> why it was left out of the last :meth:`transforms` (not finite)
        self.left_out: dict[str, str] = {}
        for joint in model.joints.values():
            origin = rpy_quaternion(*joint.rpy)
            if joint.type == "fixed":
                self.static.append(m.Transform(parent=joint.parent, child=joint.child,
                                               translation=tuple(joint.xyz), rotation=origin))
                continue
            if joint.type not in ("revolute", "continuous", "prismatic"):
                continue  # floating and planar: not driven by a joint state
            source, multiplier, offset = joint.name, 1.0, 0.0
            if joint.mimic is not None:
                resolved = model.mimic_source(joint.name)
                if resolved is None:
                    continue  # follows no joint that moves: never on tf (PLEM216)
                source, multiplier, offset = resolved
            norm = math.sqrt(sum(a * a for a in joint.axis)) or 1.0
            self.moving.append(_Moving(
                name=joint.name, parent=joint.parent, child=joint.child, xyz=tuple(joint.xyz),
                origin=origin, axis=tuple(a / norm for a in joint.axis),
                prismatic=joint.type == "prismatic", source=source, multiplier=multiplier,
                offset=offset))

    @property
    def moving_joints(self) -> list[str]:
        return [j.name for j in self.moving]

    def transforms(self, positions: dict[str, float]) -> list[m.Transform]:
        """The moving joints' transforms at ``positions`` (joint name -> rad or m); a joint
        missing from them is left out (as robot_state_publisher does), and so is one whose
        position is not finite (the reason in :attr:`left_out`). The same positions as the
        last call's give the last call's transforms, with no maths: at rest, each of the 20
        joint states a second is the same arm."""
        if positions == self._last_positions:
            return self._last_out
        out = []
        self.left_out = {}
        for j in self.moving:
            q = positions.get(j.source)
            if q is None:
                continue
            raw, q = q, j.multiplier * q + j.offset
            if not math.isfinite(q):
                self.left_out[j.name] = (
                    f"its position {j.multiplier:g} x {j.source} + {j.offset:g} is not finite"
                    if j.source != j.name else f"its position {raw!r} is not finite")
                continue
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
        self._last_positions, self._last_out = dict(positions), out
        return out
