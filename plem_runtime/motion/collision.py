"""Self-collision checking from the URDF's collision geometry, as capsules.

Every ``<collision>`` shape becomes a capsule (a segment swept by a sphere) that contains it:
a cylinder keeps its radius and axis, a sphere is a capsule of length 0, a box becomes a
capsule along its longest side whose radius covers the other two, and a mesh gets the
capsule fitted to its vertices (:mod:`plem_runtime.motion.mesh_capsules`, given as
``meshes``). :attr:`SelfCollision.without_geometry` lists the links whose collision geometry could
not be used (a mesh that could not be found or read), and the planner warns about them at
start-up; they are not checked. A link with no ``<collision>`` at all (a frame such as
``tcp``) has nothing to check, as in MoveIt, and is not warned about.

Pairs are checked unless the SRDF disables them (``disable_collisions``) or a joint connects
the two links directly (adjacent links always touch at their joint). Two capsules collide
when the distance between their segments is below the sum of their radii minus
:data:`CONTACT_SLACK` (so shapes that merely touch are not a collision).

:func:`generate_disabled_pairs` is the SRDF generator's (MoveIt Setup Assistant's) rule:
adjacent pairs, pairs in collision in the default (zero) state, and pairs in collision in
almost every random state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plem_runtime.motion.kinematics import transform
from plem_runtime.description.urdf_model import RobotModel

CONTACT_SLACK = 1e-3  # m


@dataclass(frozen=True)
class Capsule:
    link: str
    a: tuple[float, float, float]  # segment end points in the link frame (m)
    b: tuple[float, float, float]
    radius: float


def capsules_of(model: RobotModel, meshes: dict | None = None
                ) -> tuple[dict[str, list[Capsule]], list[str]]:
    """Capsules per link, and the links that have no usable collision geometry. ``meshes``
    maps (link, index of the <collision>) to the capsule fitted to that mesh."""
    out: dict[str, list[Capsule]] = {}
    missing: list[str] = []
    fitted = meshes or {}
    for name, link in model.links.items():
        caps = []
        meshes_left = False
        for index, g in enumerate(link.collisions):
            t = transform(g.xyz, g.rpy)
            if g.kind == "mesh" and (name, index) in fitted:
                c = fitted[(name, index)]
                ends = [t @ np.array([*c.a, 1.0]), t @ np.array([*c.b, 1.0])]
                caps.append(Capsule(name, tuple(ends[0][:3]), tuple(ends[1][:3]), c.radius))
                continue
            if g.kind in ("cylinder", "capsule") and g.radius and g.length is not None:
                half = g.length / 2
                ends = [t @ np.array([0, 0, -half, 1]), t @ np.array([0, 0, half, 1])]
                caps.append(Capsule(name, tuple(ends[0][:3]), tuple(ends[1][:3]), g.radius))
            elif g.kind == "sphere" and g.radius:
                c = tuple(t[:3, 3])
                caps.append(Capsule(name, c, c, g.radius))
            elif g.kind == "box" and g.size:
                order = sorted(range(3), key=lambda i: g.size[i])
                long_axis = order[2]
                radius = math.hypot(g.size[order[0]], g.size[order[1]]) / 2
                half = max(g.size[long_axis] / 2 - radius, 0.0)
                e0 = np.zeros(4)
                e1 = np.zeros(4)
                e0[3] = e1[3] = 1
                e0[long_axis], e1[long_axis] = -half, half
                caps.append(Capsule(name, tuple((t @ e0)[:3]), tuple((t @ e1)[:3]), radius))
            else:
                meshes_left = True
        if caps:
            out[name] = caps
        elif meshes_left:  # a link with no <collision> (a frame: tcp, world) has nothing
            missing.append(name)  # to check, as in MoveIt; one whose mesh failed does
    return out, missing


def segment_distance(p1, q1, p2, q2) -> float:
    """The distance between segments p1-q1 and p2-q2 (Ericson, Real-Time Collision
    Detection, 5.1.9), in pure Python for speed on 3-vectors."""
    d1 = (q1[0] - p1[0], q1[1] - p1[1], q1[2] - p1[2])
    d2 = (q2[0] - p2[0], q2[1] - p2[1], q2[2] - p2[2])
    r = (p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2])
    a = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
    e = d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]
    f = d2[0] * r[0] + d2[1] * r[1] + d2[2] * r[2]
    eps = 1e-12
    if a <= eps and e <= eps:
        s = t = 0.0
    elif a <= eps:
        s, t = 0.0, min(max(f / e, 0.0), 1.0)
    else:
        c = d1[0] * r[0] + d1[1] * r[1] + d1[2] * r[2]
        if e <= eps:
            t, s = 0.0, min(max(-c / a, 0.0), 1.0)
        else:
            b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2]
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    dx = (p1[0] + d1[0] * s) - (p2[0] + d2[0] * t)
    dy = (p1[1] + d1[1] * s) - (p2[1] + d2[1] * t)
    dz = (p1[2] + d1[2] * s) - (p2[2] + d2[2] * t)
    return math.sqrt(dx * dx + dy * dy + dz * dz)


class TreeFK:
    """Every link's frame (in the root link's frame) for a set of joint values.

    In plain floats, each frame a 12-tuple (the rotation row by row, then the position):
    with numpy 4x4 products a collision check spent 200 us here, most of an IK solve's
    check and of a plan's waypoint checks."""

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        children: dict[str, list] = {}
        for j in model.joints.values():
            children.setdefault(j.parent, []).append(j)
        order = []
        stack = [model.root_link]
        seen: set[str] = set()
        while stack:
            link = stack.pop()
            if link in seen:  # bounded: a loop (refused by parse_urdf) is walked once
                continue
            seen.add(link)
            for j in children.get(link, []):
                order.append(j)
                stack.append(j.child)
        self.order = order
        #: per joint: (name, parent, child, origin 12-tuple, kind, unit axis); kind 0: the
        #: joint does not move (fixed, or a mimic joint, held at 0), 1 revolute or
        #: continuous, 2 prismatic
        self._steps = []
        for j in order:
            o = transform(j.xyz, j.rpy)
            origin = (*(float(x) for x in o[:3, :3].reshape(-1)),
                      *(float(x) for x in o[:3, 3]))
            kind = 0
            axis = (0.0, 0.0, 1.0)
            if j.type in ("revolute", "continuous", "prismatic") and j.mimic is None:
                kind = 2 if j.type == "prismatic" else 1
                a = np.array(j.axis, dtype=float)
                axis = tuple(float(x) for x in a / np.linalg.norm(a))
            self._steps.append((j.name, j.parent, j.child, origin, kind, axis))

    def frames_floats(self, values: dict[str, float]) -> dict[str, tuple]:
        out = {self.model.root_link: _IDENTITY}
        get = values.get
        for name, parent, child, origin, kind, (ax, ay, az) in self._steps:
            t = _compose(out[parent], origin)
            if kind:
                v = get(name, 0.0)
                if kind == 2:
                    r00, r01, r02, r10, r11, r12, r20, r21, r22, px, py, pz = t
                    t = (r00, r01, r02, r10, r11, r12, r20, r21, r22,
                         px + (r00 * ax + r01 * ay + r02 * az) * v,
                         py + (r10 * ax + r11 * ay + r12 * az) * v,
                         pz + (r20 * ax + r21 * ay + r22 * az) * v)
                else:
                    c, sn = math.cos(v), math.sin(v)
                    k = 1.0 - c
                    t = _compose(t, (c + ax * ax * k, ax * ay * k - az * sn,
                                     ax * az * k + ay * sn,
                                     ay * ax * k + az * sn, c + ay * ay * k,
                                     ay * az * k - ax * sn,
                                     az * ax * k - ay * sn, az * ay * k + ax * sn,
                                     c + az * az * k, 0.0, 0.0, 0.0))
            out[child] = t
        return out

    def frames(self, values: dict[str, float]) -> dict[str, np.ndarray]:
        """The same as 4x4 matrices."""
        return {link: np.array([[t[0], t[1], t[2], t[9]], [t[3], t[4], t[5], t[10]],
                                [t[6], t[7], t[8], t[11]], [0.0, 0.0, 0.0, 1.0]])
                for link, t in self.frames_floats(values).items()}


_IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def _compose(a: tuple, b: tuple) -> tuple:
    """The frame a * b, each a 12-tuple (rotation row by row, then position)."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8, ax, ay, az = a
    b0, b1, b2, b3, b4, b5, b6, b7, b8, bx, by, bz = b
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7,
            a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7,
            a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7,
            a6 * b2 + a7 * b5 + a8 * b8,
            a0 * bx + a1 * by + a2 * bz + ax, a3 * bx + a4 * by + a5 * bz + ay,
            a6 * bx + a7 * by + a8 * bz + az)


class SelfCollision:
    def __init__(self, model: RobotModel, disabled: set[frozenset[str]],
                 meshes: dict | None = None) -> None:
        self.model = model
        self.caps, self.without_geometry = capsules_of(model, meshes)
        self.fk = TreeFK(model)
        adjacent = {frozenset((j.parent, j.child)) for j in model.joints.values()}
        links = sorted(self.caps)
        self.pairs = [(a, b) for i, a in enumerate(links) for b in links[i + 1:]
                      if frozenset((a, b)) not in disabled and frozenset((a, b)) not in adjacent]
        #: each capsule's reach from its centre: half its segment's length plus its radius
        #: (a rigid motion keeps it): the broad phase of colliding_pairs
        self._reach = {link: [0.5 * math.dist(c.a, c.b) + c.radius for c in caps]
                       for link, caps in self.caps.items()}

    def _world(self, frames: dict[str, tuple]) -> dict[str, list[tuple]]:
        """Each link's capsules in the root frame (``frames`` from frames_floats)."""
        out = {}
        for link, caps in self.caps.items():
            r0, r1, r2, r3, r4, r5, r6, r7, r8, px, py, pz = frames[link]
            out[link] = [((r0 * a0 + r1 * a1 + r2 * a2 + px, r3 * a0 + r4 * a1 + r5 * a2 + py,
                           r6 * a0 + r7 * a1 + r8 * a2 + pz),
                          (r0 * b0 + r1 * b1 + r2 * b2 + px, r3 * b0 + r4 * b1 + r5 * b2 + py,
                           r6 * b0 + r7 * b1 + r8 * b2 + pz), c.radius)
                         for c in caps for (a0, a1, a2), (b0, b1, b2) in ((c.a, c.b),)]
        return out

    def colliding_pairs(self, values: dict[str, float], first_only: bool = False
                        ) -> list[tuple[str, str]]:
        world = self._world(self.fk.frames_floats(values))
        reach = self._reach
        hits = []
        for a, b in self.pairs:
            for (pa, qa, ra), ka in zip(world[a], reach[a]):
                hit = False
                for (pb, qb, rb), kb in zip(world[b], reach[b]):
                    # broad phase: the segments are at least |centre a - centre b| minus
                    # both half-lengths apart, so centres further apart than both reaches
                    # (less the slack) cannot be within ra + rb - CONTACT_SLACK
                    bound = ka + kb - CONTACT_SLACK
                    dx = pa[0] + qa[0] - pb[0] - qb[0]  # (twice the centres' offset)
                    dy = pa[1] + qa[1] - pb[1] - qb[1]
                    dz = pa[2] + qa[2] - pb[2] - qb[2]
                    if bound <= 0.0 or dx * dx + dy * dy + dz * dz >= 4.0 * bound * bound:
                        continue
                    if segment_distance(pa, qa, pb, qb) < ra + rb - CONTACT_SLACK:
                        hit = True
                        break
                if hit:
                    hits.append((a, b))
                    if first_only:
                        return hits
                    break
        return hits

    def in_collision(self, values: dict[str, float]) -> tuple[str, str] | None:
        hits = self.colliding_pairs(values, first_only=True)
        return hits[0] if hits else None


def generate_disabled_pairs(model: RobotModel, limits: dict, samples: int = 1000,
                            seed: int = 0) -> list[tuple[str, str, str]]:
    """(link1, link2, reason) to write as SRDF disable_collisions: Adjacent, Default (in
    collision at all zeros), Always (in collision in >= 95% of random states)."""
    adjacent = sorted({tuple(sorted((j.parent, j.child))) for j in model.joints.values()})
    checker = SelfCollision(model, set())
    out = [(a, b, "Adjacent") for a, b in adjacent]
    done = {frozenset(p) for p in adjacent}
    for a, b in checker.colliding_pairs({}):
        out.append((a, b, "Default"))
        done.add(frozenset((a, b)))
    rng = np.random.default_rng(seed)
    names = list(model.actuated)
    counts: dict[tuple[str, str], int] = {}
    for _ in range(samples):
        values = {}
        for n in names:
            lim = limits.get(n)
            lo = lim.min_position if lim is not None and lim.min_position is not None else -math.pi
            hi = lim.max_position if lim is not None and lim.max_position is not None else math.pi
            values[n] = float(rng.uniform(lo, hi))
        for pair in checker.colliding_pairs(values):
            counts[pair] = counts.get(pair, 0) + 1
    for pair, n in sorted(counts.items()):
        if frozenset(pair) not in done and n >= 0.95 * samples:
            out.append((pair[0], pair[1], "Always"))
    return out
