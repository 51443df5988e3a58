"""Forward and inverse kinematics of a planning group's chain, from the URDF's joint origins
and axes (revolute, continuous and prismatic joints; mimic joints held at 0). The IK loop's
FK and Jacobian are Python written for each chain (:func:`chain_source`), the rest numpy.

The built-in solver (:class:`NumericalIK`, what ``kdl_kinematics_plugin/KDLKinematicsPlugin``
maps to) is damped least squares with an adaptive damping (Levenberg-Marquardt style) on the
6-D pose error, joints at a limit pinned. The first start is the seed, each other the
nearest to the target of a few uniformly random positions inside the joint limits, and the
first solution found is returned, as MoveIt's KDL plugin does. Its budget is iterations,
not wall time: ``kinematics_solver_timeout`` buys :attr:`NumericalIK.ITERATIONS_PER_SECOND`
iterations (the default 0.05 s, 2,500), about what a quiet 2-core PC runs in that time, and
the random restarts are seeded from the request, so a robot PC busy with its vision model
solves the same poses, with the same answers, only later (beside a CI run, the wall-time
budget solved 92-99 % of 1,000 reachable poses a robot, this one 100 %). A wall-time cap
of :attr:`NumericalIK.WALL_FACTOR` times the timeout is kept only as a last resort.
``kinematics_solver_attempts`` is read and checked but not used: MoveIt dropped it in 1.0
(moveit/moveit#1288; MoveIt 2's plugin loader warns "Kinematics solver doesn't support
#attempts anymore, but only a timeout"). Earlier versions gathered that many solutions and
returned the closest to the seed, which cost a median 1.4-1.8 ms a solve on the built-in
robots. A pose goal may leave the orientation free.

Other solvers register under the entry-point group ``plem.kinematics`` with the same
constructor ``(chain, params)`` and ``solve(target, seed, ...)`` method.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass
from operator import mul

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


def rotation_error_floats(t: tuple, r: tuple) -> tuple[float, float, float]:
    """rotation_error with row-major 3x3 rotations as 9 floats (``t`` the target, ``r`` the
    current): the IK loop's hot path."""
    t0, t1, t2, t3, t4, t5, t6, t7, t8 = t
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = r
    m00, m11, m22 = t0 * r0 + t1 * r1 + t2 * r2, t3 * r3 + t4 * r4 + t5 * r5, \
        t6 * r6 + t7 * r7 + t8 * r8
    vx = (t6 * r3 + t7 * r4 + t8 * r5) - (t3 * r6 + t4 * r7 + t5 * r8)  # m21 - m12
    vy = (t0 * r6 + t1 * r7 + t2 * r8) - (t6 * r0 + t7 * r1 + t8 * r2)  # m02 - m20
    vz = (t3 * r0 + t4 * r1 + t5 * r2) - (t0 * r3 + t1 * r4 + t2 * r5)  # m10 - m01
    angle = math.acos(max(-1.0, min(1.0, (m00 + m11 + m22 - 1) / 2)))
    if angle < 1e-9:
        return vx / 2, vy / 2, vz / 2
    if math.pi - angle < 1e-6:  # 180 degrees: the symmetric part decides (numpy, rare)
        e = rotation_error(np.array(r, dtype=float).reshape(3, 3),
                           np.array(t, dtype=float).reshape(3, 3))
        return float(e[0]), float(e[1]), float(e[2])
    k = angle / (2 * math.sin(angle))
    return vx * k, vy * k, vz * k


def _exact(x: float) -> float:
    """URDF constants that are 0 or +-1 up to rounding (rpy 1.5708 gives 6e-17), as such."""
    for v in (0.0, 1.0, -1.0):
        if abs(x - v) < 1e-12:
            return v
    return float(x)


_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def chain_source(chain: "Chain") -> str:
    """The source of ``fk_jacobian_rows(q)`` for ``chain``: straight-line code, one joint
    after another, with each joint's origin and axis folded in as constants. A value is a
    float (a constant) or a name; the rotation so far is 9 values, the position 3; a
    joint's rotation about its axis a is ``a a^T + cos (I - a a^T) + sin [a]x``, expanded
    term by term, so that no product by a zero or a one is left."""
    code = _Source("def fk_jacobian_rows(q):")
    rot, pos, cols = _forward(code, chain)
    jac = _jacobian(code, cols, pos)
    pose = ", ".join(repr(v) if isinstance(v, float) else v
                     for v in (*rot[0], *rot[1], *rot[2], *pos))
    rows = ", ".join("(" + "".join(f"{v!r}, " if isinstance(v, float) else f"{v}, "
                                   for v in (col[i] for col in jac)) + ")" for i in range(6))
    code.lines.append(f"    return ({pose}), [{rows}]")
    return "\n".join(code.lines) + "\n"


class _Source:
    """The lines of a function being written, and the names its values get (numbered in
    the order they are made)."""

    def __init__(self, first_line: str) -> None:
        self.lines = [first_line]
        self.count = 0

    def fresh(self, prefix: str) -> str:
        """A new name starting with ``prefix``."""
        self.count += 1
        return f"{prefix}{self.count}"

    def emit(self, terms, prefix: str):
        """The value of a sum of (coefficient, factors) terms: a float, a name it is
        already, or a new name assigned here."""
        const, parts = 0.0, []
        for coef, factors in terms:
            coef = _exact(coef)
            if coef == 0.0:
                continue
            if not factors:
                const += coef
                continue
            parts.append((coef, "*".join(factors)))
        const = _exact(const)
        if not parts:
            return const
        if len(parts) == 1 and parts[0][0] == 1.0 and const == 0.0 and "*" not in parts[0][1]:
            return parts[0][1]  # a name as it is
        text = []
        for coef, expr in parts:
            text.append(expr if coef == 1.0 else f"-{expr}" if coef == -1.0
                        else f"{coef!r}*{expr}")
        if const:
            text.append(repr(const))
        name = self.fresh(prefix)
        self.lines.append(f"    {name} = " + " + ".join(text).replace("+ -", "- "))
        return name

    def product(self, a, b):
        """3x3 ``a`` (values) @ ``b`` (each entry a list of (coefficient, factors))."""
        return [[self.emit([_times(a[i][k], coef, factors) for k in range(3)
                            for coef, factors in b[k][j]], "r") for j in range(3)]
                for i in range(3)]


def _times(value, coef: float, factors: tuple = ()):
    """The term coef * value * factors of a value (a float or a name)."""
    return (coef * value, factors) if isinstance(value, float) else \
        (coef, (value, *factors))


def _forward(code: _Source, chain: "Chain"):
    """The tip's rotation (3x3 values) and position (3 values), joint after joint: its
    origin, then its motion (a turn about its axis, or a slide along it); and each moving
    joint's (prismatic, position, axis in the base frame), for the Jacobian."""
    rot, pos, cols = _IDENTITY, [0.0, 0.0, 0.0], []
    for j in chain.joints:
        o = [_exact(x) for x in j.origin[:3, 3]]
        r = tuple(tuple(_exact(x) for x in row) for row in j.origin[:3, :3])
        pos = [code.emit([_times(pos[i], 1.0)] + [_times(rot[i][k], o[k]) for k in range(3)],
                         "p") for i in range(3)]
        if r != _IDENTITY:
            rot = code.product(rot, [[[(r[k][m], ())] for m in range(3)] for k in range(3)])
        if j.index < 0:
            continue
        a = [_exact(x) for x in j.axis]
        w = [code.emit([_times(rot[i][k], a[k]) for k in range(3)], "w") for i in range(3)]
        cols.append((j.type == "prismatic", pos, w))
        if j.type == "prismatic":
            pos = [code.emit([_times(pos[i], 1.0), _times(w[i], 1.0, (f"q[{j.index}]",))], "p")
                   for i in range(3)]
            continue
        c = code.fresh("c")
        sn = f"s{c[1:]}"
        code.lines.append(f"    {c} = cos(q[{j.index}])")
        code.lines.append(f"    {sn} = sin(q[{j.index}])")
        skew = [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
        rot = code.product(rot, [[[(a[i] * a[k], ()), ((1.0 if i == k else 0.0) - a[i] * a[k],
                                                       (c,)), (skew[i][k], (sn,))]
                                  for k in range(3)] for i in range(3)])
    return rot, pos, cols


def _jacobian(code: _Source, cols, tip):
    """The geometric Jacobian's columns (6 values each): a prismatic joint moves the tip
    along its axis ``w``; a revolute one turns it about ``w`` through its position ``o``,
    ``w x (tip - o)``, with ``w`` its angular part."""
    jac = []
    for prismatic, o, w in cols:
        if prismatic:
            jac.append([*w, 0.0, 0.0, 0.0])
            continue
        d = [code.emit([_times(tip[i], 1.0), _times(o[i], -1.0)], "d") for i in range(3)]

        def cross(a1, b1, a2, b2):  # a1*b1 - a2*b2, each a value
            return code.emit([_mul(a1, b1, 1.0), _mul(a2, b2, -1.0)], "v")
        jac.append([cross(w[1], d[2], w[2], d[1]), cross(w[2], d[0], w[0], d[2]),
                    cross(w[0], d[1], w[1], d[0]), *w])
    return jac


def _mul(a, b, coef: float):
    """The term coef * a * b of two values (floats or names)."""
    if isinstance(a, float) and isinstance(b, float):
        return (coef * a * b, ())
    if isinstance(a, float):
        return (coef * a, (b,))
    if isinstance(b, float):
        return (coef * b, (a,))
    return (coef, (a, b))


def damped_source(n: int, dof: int) -> str:
    """The source of ``damped(rows, e, lam2)``: the damped least-squares step
    ``J^T (J J^T + lam2 I)^-1 e`` for an ``n`` x ``dof`` Jacobian (its rows, plain floats),
    as straight-line code: ``J J^T`` (symmetric, so half of it), its Cholesky factor, the
    two triangular solves and the product by ``J^T``, each entry a local. numpy's
    ``linalg.solve`` spent 8-27 us a call in its Python wrapper on 6x6 (more than the
    chain's FK); this is a third of that."""
    ln = ["def damped(rows, e, lam2):"]
    for i in range(n):
        ln.append(f"    {', '.join(f'j{i}_{k}' for k in range(dof))}, = rows[{i}]")
    ln.append(f"    {', '.join(f'e{i}' for i in range(n))}, = e")
    for i in range(n):
        for k in range(i + 1):
            dot = " + ".join(f"j{i}_{c}*j{k}_{c}" for c in range(dof))
            ln.append(f"    a{i}_{k} = {dot}" + (" + lam2" if i == k else ""))
    for i in range(n):  # Cholesky, a = L L^T
        for k in range(i):
            sub = "".join(f" - l{i}_{c}*l{k}_{c}" for c in range(k))
            ln.append(f"    l{i}_{k} = (a{i}_{k}{sub}) / l{k}_{k}")
        sub = "".join(f" - l{i}_{c}*l{i}_{c}" for c in range(i))
        ln.append(f"    l{i}_{i} = sqrt(a{i}_{i}{sub})")
    for i in range(n):  # L y = e
        sub = "".join(f" - l{i}_{c}*y{c}" for c in range(i))
        ln.append(f"    y{i} = (e{i}{sub}) / l{i}_{i}")
    for i in range(n - 1, -1, -1):  # L^T x = y
        sub = "".join(f" - l{c}_{i}*x{c}" for c in range(i + 1, n))
        ln.append(f"    x{i} = (y{i}{sub}) / l{i}_{i}")
    cols = ", ".join(" + ".join(f"j{i}_{k}*x{i}" for i in range(n)) for k in range(dof))
    ln.append(f"    return [{cols}]")
    return "\n".join(ln) + "\n"


_DAMPED: dict[tuple[int, int], object] = {}


def damped_step(n: int, dof: int):
    """The compiled :func:`damped_source` for ``n`` x ``dof`` (cached)."""
    fn = _DAMPED.get((n, dof))
    if fn is None:
        namespace = {"sqrt": math.sqrt}
        exec(compile(damped_source(n, dof), f"<damped {n}x{dof}>", "exec"), namespace)
        fn = _DAMPED[(n, dof)] = namespace["damped"]
    return fn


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

    def fk_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(tip pose, 6xn geometric Jacobian in the base frame)."""
        (r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz), rows = \
            self.fk_jacobian_rows(q)
        pose = np.array([[r00, r01, r02, px], [r10, r11, r12, py], [r20, r21, r22, pz],
                         [0.0, 0.0, 0.0, 1.0]])
        return pose, np.array(rows, dtype=float).reshape(6, self.dof)

    def fk_jacobian_rows(self, q) -> tuple[tuple, list]:
        """fk_jacobian as plain floats, the IK loop's hot path: ((r00, r01, ..., r22, px,
        py, pz), the Jacobian's 6 rows). A function written for this chain (see
        :func:`chain_source`): its joints' constants folded in, no product by a zero or a
        one (most URDF origins and axes are made of them)."""
        fast = self.__dict__.get("_fast")
        if fast is None:
            namespace = {"cos": math.cos, "sin": math.sin}
            exec(compile(chain_source(self), f"<fk {self.base} -> {self.tip}>", "exec"),
                 namespace)
            fast = self._fast = namespace["fk_jacobian_rows"]
        return fast(q)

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

    #: The largest joint move of one iteration, rad (or m).
    STEP = 1.0
    #: Iterations of budget per second of ``kinematics_solver_timeout``: about this loop's
    #: rate on a quiet 2-core PC (an iteration costs about 20 us), so the default 0.05 s is
    #: 2,500 iterations and a quiet machine ends near MoveIt's timeout; a loaded one takes
    #: longer and solves the same poses.
    ITERATIONS_PER_SECOND = 50_000
    #: The wall-time cap, a multiple of the timeout: only a last resort against a machine
    #: this much slower than the one above; never what decides a solve on a busy robot PC.
    WALL_FACTOR = 10
    #: Iterations from one start before a fresh one, and the stall rule: a start still
    #: STALL_ERROR (m, plus 0.2 m a rad) away after STALL_AT iterations is given up. With
    #: the damping's start LAMBDA0 and joints pinned at their limits (see _converge), these
    #: halved the mean iterations a solve takes on the six benchmark robots (100, 30, 0.02,
    #: 0.05 and no pinning before: Indy7 72 -> 39, FR3 84 -> 38; the median start, 9-11
    #: iterations, is unchanged), so the budget's tail reaches more restarts.
    ITERATIONS_PER_START = 40
    STALL_AT = 15
    STALL_ERROR = 0.05
    LAMBDA0 = 0.2
    #: Random positions drawn for a restart, the nearest to the target taken; each one's
    #: FK is charged to the budget as an iteration (it costs about a third of one). 4
    #: took the Indy7's failures on 2,000 reachable poses from 1 to 0 and its mean
    #: iterations from 44 to 36.
    CANDIDATES = 4

    def __init__(self, chain: Chain, params: GroupKinematics) -> None:
        self.chain = chain
        self.params = params

    def _converge(self, target: np.ndarray, q: np.ndarray, orientation: bool,
                  budget: list, deadline: float, stop=None) -> np.ndarray | None:
        """Damped least squares from ``q``: the solution, or None (stalling,
        ITERATIONS_PER_START iterations, ``budget[0]`` iterations spent, past the wall-time
        ``deadline``, or ``stop`` set). Each iteration takes one from ``budget[0]``. A joint
        at its limit that the step would push past it is pinned: its Jacobian column
        zeroed and the step solved again, so the others move the tip instead of the step
        being clamped away (the FR3's home lies on two of its limits). Plain
        floats but for the damped solve, and the chain's own written FK
        (:func:`chain_source`): numpy's per-call cost dominated 6-element maths. An
        iteration moves no joint more than STEP (0.5 took a median 1.7 ms a solve on the
        built-in robots, 1.0 took 1.1 ms, at the same success rate)."""
        chain = self.chain
        rows_of = chain.fk_jacobian_rows
        lower, upper, wrap = self._limits()
        tx, ty, tz = float(target[0, 3]), float(target[1, 3]), float(target[2, 3])
        trot = tuple(float(x) for x in target[:3, :3].reshape(-1))
        qs = [float(x) for x in q]
        dof = len(qs)
        damped = damped_step(6 if orientation else 3, dof)
        lam = self.LAMBDA0
        last = math.inf
        edge = True  # a start may lie on a limit (a clamped seed)
        clock = time.perf_counter
        for it in range(self.ITERATIONS_PER_START):
            if budget[0] <= 0:
                return None
            budget[0] -= 1
            pose, jrows = rows_of(qs)
            ex, ey, ez = tx - pose[9], ty - pose[10], tz - pose[11]
            ep = math.sqrt(ex * ex + ey * ey + ez * ez)
            if orientation:
                wx, wy, wz = rotation_error_floats(trot, pose[:9])
                eo = math.sqrt(wx * wx + wy * wy + wz * wz)
                e = (ex, ey, ez, wx, wy, wz)
            else:
                eo = 0.0
                e = (ex, ey, ez)
            if ep < POSITION_TOLERANCE and eo < ORIENTATION_TOLERANCE:
                return np.array(qs)
            err = ep + 0.2 * eo
            if it == self.STALL_AT and err > self.STALL_ERROR:
                return None  # stalling far from the goal: a fresh start is cheaper
            lam = max(1e-4, lam * 0.5) if err < last else min(1.0, lam * 4)
            last = min(err, last)
            dq = damped(jrows, e, lam * lam)
            if edge:  # some joint is at a limit (the only time one can be pinned)
                pinned = [i for i in range(dof) if not wrap[i] and (
                    (qs[i] <= lower[i] and dq[i] < 0) or (qs[i] >= upper[i] and dq[i] > 0))]
                if pinned:  # at a limit and pushed past it: the other joints do the work
                    mask = [0.0 if k in pinned else 1.0 for k in range(dof)]
                    jrows = [tuple(map(mul, r, mask)) for r in jrows]  # (columns zeroed)
                    dq = damped(jrows, e, lam * lam)
                edge = bool(pinned)  # a pinned joint stays at its limit
            step = max(map(abs, dq))
            scale = self.STEP / step if step > self.STEP else 1.0
            for i in range(dof):
                v = qs[i] + dq[i] * scale
                if wrap[i]:
                    qs[i] = (v + math.pi) % (2 * math.pi) - math.pi
                elif v < lower[i]:
                    qs[i], edge = lower[i], True
                elif v > upper[i]:
                    qs[i], edge = upper[i], True
                else:
                    qs[i] = v
            if clock() > deadline or (stop is not None and stop.is_set()):
                return None
        return None

    def _limits(self) -> tuple[list, list, list]:
        """The chain's limits as floats (clamp's, for the hot path)."""
        cached = getattr(self, "_limits_cache", None)
        if cached is None or cached[0] is not self.chain:
            chain = self.chain
            lower = [float(x) for x in np.broadcast_to(chain.lower, (chain.dof,))]
            upper = [float(x) for x in np.broadcast_to(chain.upper, (chain.dof,))]
            wrap = [bool(x) for x in np.broadcast_to(chain.continuous, (chain.dof,))]
            cached = self._limits_cache = (chain, lower, upper, wrap)
        return cached[1], cached[2], cached[3]

    def budget(self, timeout: float | None) -> tuple[float, float]:
        """(iterations, wall-time cap in s) of a solve given ``timeout``
        (kinematics_solver_timeout when None): ITERATIONS_PER_SECOND and WALL_FACTOR."""
        timeout = self.params.kinematics_solver_timeout if timeout is None else timeout
        return math.ceil(timeout * self.ITERATIONS_PER_SECOND) if math.isfinite(timeout) \
            else math.inf, timeout * self.WALL_FACTOR

    def solve(self, target: np.ndarray, seed: np.ndarray, *, orientation: bool = True,
              timeout: float | None = None, rng: np.random.Generator | None = None,
              accept=None, restarts: int | None = None, stop=None,
              wall: float | None = None) -> np.ndarray | None:
        """Joint positions reaching ``target`` (4x4, base frame), or None.

        Starts from the seed, then from random positions inside the limits, until the
        iteration budget that ``timeout`` (kinematics_solver_timeout) buys is spent (see
        :meth:`budget`); the first solution that ``accept(q)`` takes (a collision check) is
        returned. A solution reached from the seed is the one nearest the seed there is.
        The restarts come from ``rng``, by default a generator seeded from the request
        (target and seed): the same request gets the same answer, however busy the
        machine. ``restarts`` bounds the random restarts by count too. ``wall`` (s, default
        WALL_FACTOR x timeout) is the last-resort wall-time cap. ``stop`` (a
        threading.Event) abandons the search within one iteration when set: a stopping
        planner never waits for a budget."""
        iterations, cap = self.budget(timeout)
        cap = cap if wall is None else wall
        seed = np.asarray(seed, dtype=float)
        deadline = time.perf_counter() + cap
        start = self.chain.clamp(seed)
        budget = [iterations]
        tries = 0
        while budget[0] > 0 and time.perf_counter() < deadline:
            if (restarts is not None and tries > restarts) or \
                    (stop is not None and stop.is_set()):
                break
            tries += 1
            q = self._converge(target, start.copy(), orientation, budget, deadline, stop)
            if q is not None and (accept is None or accept(q)):
                return q
            # made at the first restart: 24 us, a tenth of a solve from the seed
            rng = rng or np.random.default_rng(request_seed(target, seed, orientation))
            start = self._restart(rng, target, orientation)
            budget[0] -= self.CANDIDATES  # their FKs, each about an iteration's cost
        return None

    def _restart(self, rng: np.random.Generator, target: np.ndarray,
                 orientation: bool) -> np.ndarray:
        """A fresh start: the nearest to ``target`` (tip error as in _converge) of
        CANDIDATES random positions inside the limits."""
        rows_of = self.chain.fk_jacobian_rows
        tx, ty, tz = float(target[0, 3]), float(target[1, 3]), float(target[2, 3])
        trot = tuple(float(x) for x in target[:3, :3].reshape(-1))
        best, best_err = None, math.inf
        for _ in range(self.CANDIDATES):
            q = self.chain.random(rng)
            pose, _ = rows_of(q.tolist())
            err = math.dist((tx, ty, tz), pose[9:12])
            if orientation:
                err += 0.2 * math.hypot(*rotation_error_floats(trot, pose[:9]))
            if err < best_err:
                best, best_err = q, err
        return best


def request_seed(target: np.ndarray, seed: np.ndarray, orientation: bool) -> int:
    """A seed for a request's random restarts, from its target and seed (their bytes)."""
    data = np.ascontiguousarray(target, dtype=float).tobytes() + \
        np.ascontiguousarray(seed, dtype=float).tobytes() + bytes([orientation])
    return zlib.crc32(data)
