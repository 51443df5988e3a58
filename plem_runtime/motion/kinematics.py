"""Forward and inverse kinematics of a planning group's chain, from the URDF's joint origins
and axes (numpy; revolute, continuous and prismatic joints; mimic joints held at 0).

The built-in solver (:class:`NumericalIK`, what ``kdl_kinematics_plugin/KDLKinematicsPlugin``
maps to) is damped least squares with an adaptive damping (Levenberg-Marquardt style) on the
6-D pose error. The first start is the seed, the others uniformly random positions inside
the joint limits, and the first solution found is returned, as MoveIt's KDL plugin does:
restarts are bounded by ``kinematics_solver_timeout`` alone. ``kinematics_solver_attempts``
is read and checked but not used: MoveIt dropped it in 1.0 (moveit/moveit#1288; MoveIt 2's
plugin loader warns "Kinematics solver doesn't support #attempts anymore, but only a
timeout"). Earlier versions gathered that many solutions and returned the closest to the
seed, which cost a median 1.4-1.8 ms a solve on the built-in robots. A pose goal may leave
the orientation free.

Other solvers register under the entry-point group ``plem.kinematics`` with the same
constructor ``(chain, params)`` and ``solve(target, seed, ...)`` method.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from plem_runtime.description.kinematics_config import GroupKinematics
from plem_runtime.plan import JointPlan
from plem_runtime.description.urdf_model import RobotModel

POSITION_TOLERANCE = 1e-4  # m
ORIENTATION_TOLERANCE = 1e-3  # rad


def rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def transform(xyz, rpy) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rpy_matrix(*rpy)
    t[:3, 3] = xyz
    return t


def axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def quaternion_matrix(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-12:
        raise ValueError("zero quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_quaternion(r: np.ndarray) -> list[float]:
    """(x, y, z, w) of a rotation matrix."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, \
            (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, \
            (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, \
            (r[1, 2] + r[2, 1]) / s
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, \
            (r[1, 2] + r[2, 1]) / s, 0.25 * s
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return [float(x), float(y), float(z), float(w)]


def rotation_error(current: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rotation vector (axis * angle, base frame) taking ``current`` to ``target``."""
    r = target @ current.T
    cos = max(-1.0, min(1.0, (r[0, 0] + r[1, 1] + r[2, 2] - 1) / 2))
    angle = math.acos(cos)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-9:
        return v / 2
    if math.pi - angle < 1e-6:  # 180 degrees: the axis from the symmetric part
        w, vecs = np.linalg.eigh((r + r.T) / 2)
        axis = vecs[:, int(np.argmax(w))]
        return axis * angle
    return v * (angle / (2 * math.sin(angle)))


@dataclass
class ChainJoint:
    name: str
    type: str  # fixed | revolute | continuous | prismatic
    origin: np.ndarray  # 4x4 from the parent link
    axis: np.ndarray
    index: int  # in the chain's variable vector; -1 when fixed
    child: str


class Chain:
    """The kinematic chain of a group, ``base`` link to ``tip`` link."""

    def __init__(self, model: RobotModel, base: str, tip: str, limits: dict[str, JointPlan]):
        joints = model.chain(base, tip)
        if joints is None:
            raise ValueError(f"'{tip}' is not below '{base}'")
        self.base, self.tip = base, tip
        self.joints: list[ChainJoint] = []
        self.names: list[str] = []
        for j in joints:
            variable = j.type in ("revolute", "continuous", "prismatic") and j.mimic is None
            axis = np.array(j.axis, dtype=float)
            if variable:
                axis = axis / np.linalg.norm(axis)
            self.joints.append(ChainJoint(j.name, j.type if variable else "fixed",
                                          transform(j.xyz, j.rpy), axis,
                                          len(self.names) if variable else -1, j.child))
            if variable:
                self.names.append(j.name)
        n = len(self.names)
        self.lower = np.full(n, -math.pi)
        self.upper = np.full(n, math.pi)
        self.continuous = np.zeros(n, dtype=bool)
        for i, name in enumerate(self.names):
            lim = limits.get(name)
            if lim is not None and lim.min_position is not None:
                self.lower[i], self.upper[i] = lim.min_position, lim.max_position
            elif lim is not None:
                self.continuous[i] = True

    @property
    def dof(self) -> int:
        return len(self.names)

    def frames(self, q) -> dict[str, np.ndarray]:
        """Every link frame along the chain, base frame = identity."""
        t = np.eye(4)
        out = {self.base: t}
        for j in self.joints:
            t = t @ j.origin
            if j.index >= 0:
                m = np.eye(4)
                if j.type == "prismatic":
                    m[:3, 3] = j.axis * q[j.index]
                else:
                    m[:3, :3] = axis_rotation(j.axis, q[j.index])
                t = t @ m
            out[j.child] = t
        return out

    def fk(self, q) -> np.ndarray:
        t = np.eye(4)
        for j in self.joints:
            t = t @ j.origin
            if j.index >= 0:
                if j.type == "prismatic":
                    m = np.eye(4)
                    m[:3, 3] = j.axis * q[j.index]
                    t = t @ m
                else:
                    r = axis_rotation(j.axis, q[j.index])
                    t = t.copy()
                    t[:3, :3] = t[:3, :3] @ r
        return t

    def _prepare_fast(self) -> None:
        """Per-joint constants as plain floats for the pure-Python hot path (numpy's
        per-call overhead dominates 3x3 maths)."""
        self._fast = []
        for j in self.joints:
            r = j.origin[:3, :3]
            self._fast.append((
                tuple(float(x) for x in j.origin[:3, 3]),
                tuple(float(x) for x in r.reshape(-1)),
                tuple(float(x) for x in j.axis), j.index,
                0 if j.index < 0 else (2 if j.type == "prismatic" else 1)))

    def fk_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(tip pose, 6xn geometric Jacobian in the base frame)."""
        if not hasattr(self, "_fast"):
            self._prepare_fast()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
        px = py = pz = 0.0
        cols = []
        for (ox, oy, oz), c, (ax, ay, az), index, kind in self._fast:
            px += r00 * ox + r01 * oy + r02 * oz
            py += r10 * ox + r11 * oy + r12 * oz
            pz += r20 * ox + r21 * oy + r22 * oz
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
                r00 * c[0] + r01 * c[3] + r02 * c[6], r00 * c[1] + r01 * c[4] + r02 * c[7],
                r00 * c[2] + r01 * c[5] + r02 * c[8],
                r10 * c[0] + r11 * c[3] + r12 * c[6], r10 * c[1] + r11 * c[4] + r12 * c[7],
                r10 * c[2] + r11 * c[5] + r12 * c[8],
                r20 * c[0] + r21 * c[3] + r22 * c[6], r20 * c[1] + r21 * c[4] + r22 * c[7],
                r20 * c[2] + r21 * c[5] + r22 * c[8])
            if kind == 0:
                continue
            wx = r00 * ax + r01 * ay + r02 * az
            wy = r10 * ax + r11 * ay + r12 * az
            wz = r20 * ax + r21 * ay + r22 * az
            cols.append((kind, px, py, pz, wx, wy, wz))
            v = q[index]
            if kind == 2:
                px += wx * v
                py += wy * v
                pz += wz * v
                continue
            cs, sn = math.cos(v), math.sin(v)
            k = 1 - cs
            m00, m01, m02 = cs + ax * ax * k, ax * ay * k - az * sn, ax * az * k + ay * sn
            m10, m11, m12 = ay * ax * k + az * sn, cs + ay * ay * k, ay * az * k - ax * sn
            m20, m21, m22 = az * ax * k - ay * sn, az * ay * k + ax * sn, cs + az * az * k
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
                r00 * m00 + r01 * m10 + r02 * m20, r00 * m01 + r01 * m11 + r02 * m21,
                r00 * m02 + r01 * m12 + r02 * m22,
                r10 * m00 + r11 * m10 + r12 * m20, r10 * m01 + r11 * m11 + r12 * m21,
                r10 * m02 + r11 * m12 + r12 * m22,
                r20 * m00 + r21 * m10 + r22 * m20, r20 * m01 + r21 * m11 + r22 * m21,
                r20 * m02 + r21 * m12 + r22 * m22)
        pose = np.array([[r00, r01, r02, px], [r10, r11, r12, py], [r20, r21, r22, pz],
                         [0.0, 0.0, 0.0, 1.0]])
        jac = np.zeros((6, self.dof))
        for i, (kind, ox, oy, oz, wx, wy, wz) in enumerate(cols):
            if kind == 2:
                jac[0, i], jac[1, i], jac[2, i] = wx, wy, wz
            else:
                dx, dy, dz = px - ox, py - oy, pz - oz
                jac[0, i] = wy * dz - wz * dy
                jac[1, i] = wz * dx - wx * dz
                jac[2, i] = wx * dy - wy * dx
                jac[3, i], jac[4, i], jac[5, i] = wx, wy, wz
        return pose, jac

    def fk_jacobian_reference(self, q) -> tuple[np.ndarray, np.ndarray]:
        """The same with numpy matrices (for tests of the fast path)."""
        t = np.eye(4)
        origins, axes, kinds = [], [], []
        for j in self.joints:
            t = t @ j.origin
            if j.index >= 0:
                axis_w = t[:3, :3] @ j.axis
                origins.append(t[:3, 3].copy())
                axes.append(axis_w)
                kinds.append(j.type)
                if j.type == "prismatic":
                    m = np.eye(4)
                    m[:3, 3] = j.axis * q[j.index]
                    t = t @ m
                else:
                    t = t.copy()
                    t[:3, :3] = t[:3, :3] @ axis_rotation(j.axis, q[j.index])
        p = t[:3, 3]
        jac = np.zeros((6, self.dof))
        for i, (o, a, kind) in enumerate(zip(origins, axes, kinds)):
            if kind == "prismatic":
                jac[:3, i] = a
            else:
                jac[:3, i] = np.cross(a, p - o)
                jac[3:, i] = a
        return t, jac

    def clamp(self, q: np.ndarray) -> np.ndarray:
        out = np.clip(q, self.lower, self.upper)
        if self.continuous.any():
            out[self.continuous] = (q[self.continuous] + math.pi) % (2 * math.pi) - math.pi
        return out

    def random(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.lower, self.upper)


class NumericalIK:
    """Damped least squares with random restarts (see the module docstring)."""

    def __init__(self, chain: Chain, params: GroupKinematics) -> None:
        self.chain = chain
        self.params = params

    def _converge(self, target: np.ndarray, q: np.ndarray, orientation: bool,
                  deadline: float) -> np.ndarray | None:
        chain = self.chain
        lam = 0.05
        rows = 6 if orientation else 3
        eye = np.eye(rows)
        last = math.inf
        for it in range(100):
            pose, jac = chain.fk_jacobian(q)
            e = np.empty(rows)
            e[:3] = target[:3, 3] - pose[:3, 3]
            if orientation:
                e[3:] = rotation_error(pose[:3, :3], target[:3, :3])
            ep = float(np.linalg.norm(e[:3]))
            eo = float(np.linalg.norm(e[3:])) if orientation else 0.0
            if ep < POSITION_TOLERANCE and eo < ORIENTATION_TOLERANCE:
                return q
            err = ep + 0.2 * eo
            if it == 30 and err > 0.02:
                return None  # stagnating far from the goal: a fresh start is cheaper
            lam = max(1e-4, lam * 0.5) if err < last else min(1.0, lam * 4)
            last = min(err, last)
            j = jac[:rows]
            dq = j.T @ np.linalg.solve(j @ j.T + (lam * lam) * eye, e)
            step = float(np.max(np.abs(dq)))
            if step > 0.5:
                dq *= 0.5 / step
            q = chain.clamp(q + dq)
            if time.perf_counter() > deadline:
                return None
        return None

    def solve(self, target: np.ndarray, seed: np.ndarray, *, orientation: bool = True,
              timeout: float | None = None, rng: np.random.Generator | None = None,
              accept=None, restarts: int | None = None) -> np.ndarray | None:
        """Joint positions reaching ``target`` (4x4, base frame), or None.

        Starts from the seed, then from random positions inside the limits, until
        ``timeout`` (kinematics_solver_timeout) has passed; the first solution that
        ``accept(q)`` takes (a collision check) is returned. A solution reached from the
        seed is the one nearest the seed there is. ``restarts`` bounds the random restarts
        by count, for a result that does not depend on how busy the machine is (pass
        ``timeout=math.inf`` with it)."""
        timeout = self.params.kinematics_solver_timeout if timeout is None else timeout
        rng = rng or np.random.default_rng()
        deadline = time.perf_counter() + timeout
        start = self.chain.clamp(np.asarray(seed, dtype=float))
        tries = 0
        while time.perf_counter() < deadline:
            if restarts is not None and tries > restarts:
                break
            tries += 1
            q = self._converge(target, start.copy(), orientation, deadline)
            if q is not None and (accept is None or accept(q)):
                return q
            start = self.chain.random(rng)
        return None
