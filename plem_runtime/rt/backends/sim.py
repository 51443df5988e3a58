"""The simulated arm: the default backend, good enough to run controllers against.

Each joint follows its position command like a stiff position-controlled servo: a
critically damped second-order response (natural frequency :data:`OMEGA`) with the command's
velocity as feedforward, its velocity and acceleration saturated at the joint's limits. The
loop is written as a velocity loop around a position term that never asks for more speed
than the acceleration limit can take back before the command (``sqrt(2 a e)``): a plain PD
saturated at the acceleration limit overshoots a large error (a command that jumped after a
stall of the loop) and settles into a limit cycle of about ``v^2 / a`` (measured: +-0.65 rad
on an FR3 joint, forever). For small errors the two laws are the same. The
effort is an estimate, ``inertia * acceleration + damping * velocity``. With ``hold`` (brakes
on) the joints stop where they are. Compliant (``set_compliant(True)``, FREEDRIVE) the
servo lets go: the arm is gravity-compensated and moved only from outside (a hand; tests move
``p``), its velocity measured from the position change between reads. A servo that kept its
velocity feedforward while commanded its own measured position would run away with the hand
(measured: a 0.2 rad push became 0.85 rad and kept going).

Faults can be injected for tests (``inject``): a joint that stops following (``stuck_joint``),
an encoder jump (``encoder_jump``), or a communication loss (``communication_loss``: every
read and write raises BackendError until ``clear``).
"""

from __future__ import annotations

import math
from operator import add
from typing import Sequence

from plem_runtime.rt.backends import BackendError, BackendState

OMEGA = 60.0  # rad/s, servo bandwidth
SUBSTEP = 0.001  # s, integration step (one per 1 kHz cycle)
BRAKE_SHARE = 0.5  # of the acceleration limit the position term may plan to brake with


class SimulatedArm:
    simulated = True  # (rt.backends.simulated: its simulator calls are served)

    def __init__(self, joints, params: dict | None = None) -> None:
        self.names = [j.name for j in joints]
        self.vmax = [j.max_velocity for j in joints]
        self.amax = [j.max_acceleration for j in joints]
        self.lo = [j.min_position if j.min_position is not None else -math.inf for j in joints]
        self.hi = [j.max_position if j.max_position is not None else math.inf for j in joints]
        self.effort_max = [j.max_effort or math.inf for j in joints]
        n = len(self.names)
        self.p = [float(j.initial) for j in joints]
        self.v = [0.0] * n
        self.acc = [0.0] * n
        self.cmd = list(self.p)
        self.cmd_v = [0.0] * n
        self.hold = True
        self.compliant = False
        self._read_p = list(self.p)  # positions at the last read (compliant velocity)
        #: under the brakes: (positions, offsets, the position read from them), read again
        #: while they are the same; None: moving, compliant, or not read yet
        self._held_state: tuple | None = None
        #: a subclass that advances its own way (a brake that slips) is advanced every read
        self._rests = type(self)._advance is SimulatedArm._advance
        self.t = None
        self.inertia = [max(0.2, 1.5 - 0.2 * i) for i in range(n)]
        self.damping = 2.0
        self.stuck: set[int] = set()
        self.offset = [0.0] * n
        self.comm_lost = False
        self.connected = False
        #: The driver's cycle (s): commands are one cycle apart, for the velocity feedforward.
        self.period = float((params or {}).get("period", 0.001))

    def set_compliant(self, on: bool) -> None:
        """FREEDRIVE: let the arm be moved by hand (True), or servo again (False, from
        wherever the hand left it: the driver's next command is that position)."""
        self.compliant = bool(on)
        self.cmd = list(self.p)
        self.cmd_v = [0.0] * len(self.p)

    def restore(self, positions: Sequence[float]) -> None:
        """Resume at ``positions`` (at rest): where the arm was when the previous RT driver
        stopped or died, as a real arm's encoders would report it after a restart."""
        for i, x in enumerate(list(positions)[:len(self.p)]):
            self.p[i] = self.cmd[i] = min(max(float(x), self.lo[i]), self.hi[i])
            self.v[i] = self.acc[i] = self.cmd_v[i] = 0.0

    def positions(self) -> list[float]:
        return list(self.p)

    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        self.connected = False

    # faults ---------------------------------------------------------------------------------
    def inject(self, kind: str, joint: int = 0, amount: float = 0.5) -> str:
        if kind == "stuck_joint":
            self.stuck.add(joint)
        elif kind == "encoder_jump":
            self.offset[joint] += amount
        elif kind == "communication_loss":
            self.comm_lost = True
        elif kind == "clear":
            self.stuck.clear()
            self.offset = [0.0] * len(self.offset)
            self.comm_lost = False
        else:
            raise ValueError(f"unknown fault kind {kind!r} (stuck_joint, encoder_jump, "
                             "communication_loss, clear)")
        return kind

    # the loop's calls -----------------------------------------------------------------------
    def _advance(self, now: float) -> None:
        if self.t is None:
            self.t = now
            return
        elapsed = min(now - self.t, 0.1)
        self.t = now
        if self.compliant:
            for i, (p, q) in enumerate(zip(self.p, self._read_p)):
                self.v[i] = (p - q) / elapsed if elapsed > 0 else 0.0
                self.acc[i] = 0.0
            return
        if self.hold:  # the brakes: every joint stands
            n = len(self.p)
            self.v, self.acc = [0.0] * n, [0.0] * n
            return
        steps = max(1, int(math.ceil(elapsed / SUBSTEP)))
        h = elapsed / steps
        kd = 2 * OMEGA
        for _ in range(steps):
            for i in range(len(self.p)):
                if self.hold or i in self.stuck:
                    self.v[i] = self.acc[i] = 0.0
                    continue
                e = self.cmd[i] - self.p[i]
                # kp e + kd (cv - v) = kd (v_ref - v) with v_ref = cv + (kp / kd) e; the
                # position term is capped at the speed that can still brake onto the command
                reach = min(OMEGA / 2 * abs(e),
                            math.sqrt(BRAKE_SHARE * 2 * self.amax[i] * abs(e)))
                v_ref = self.cmd_v[i] + math.copysign(reach, e)
                a = kd * (v_ref - self.v[i])
                a = max(-self.amax[i], min(self.amax[i], a))
                v = max(-self.vmax[i], min(self.vmax[i], self.v[i] + a * h))
                self.acc[i] = (v - self.v[i]) / h if h > 0 else 0.0
                self.v[i] = v
                self.p[i] = min(max(self.p[i] + v * h, self.lo[i]), self.hi[i])

    def read_state(self, now: float) -> BackendState:
        if self.comm_lost:
            raise BackendError("simulated communication loss")
        held = self._held_state
        if held is not None and self.hold and not self.compliant and \
                held[0] == self.p and held[1] == self.offset:
            # at rest under the brakes, as it was read last (its velocity and acceleration
            # zeroed then): nothing to integrate while its positions and offsets are the
            # same (compared, not trusted: a test moves ``p``, a fault ``offset``, in place).
            # Fresh lists: what a caller or a subclass does to a state stays in that one
            n = len(held[2])
            self.t = now
            return BackendState(list(held[2]), [0.0] * n, [0.0] * n)
        self._advance(now)
        self._held_state = None
        # one snapshot of each: a fault injected meanwhile (a Zenoh thread's) is in the
        # next read, never cached beside a state computed without it
        p, offset = list(self.p), list(self.offset)
        self._read_p = p
        if self.hold:  # at rest under the brakes: no effort (v and acc are 0)
            effort = [0.0] * len(p)
        else:
            effort = [max(-e, min(e, self.inertia[i] * self.acc[i] + self.damping * self.v[i]))
                      for i, e in enumerate(self.effort_max)]
        position = list(map(add, p, offset))
        if self.hold and not self.compliant and self._rests:
            self._held_state = (p, offset, tuple(position))
        return BackendState(position, list(self.v), effort)

    def write_command(self, position: Sequence[float], hold: bool) -> None:
        if self.comm_lost:
            raise BackendError("simulated communication loss")
        if hold and self.hold and position == self.cmd:  # held where it stands, again
            if any(self.cmd_v):
                self.cmd_v = [0.0] * len(self.cmd)
            return
        dt = self.period
        self.cmd_v = [(p - c) / dt for p, c in zip(position, self.cmd)]
        self.cmd = list(position)
        if hold and not self.hold:
            self.cmd_v = [0.0] * len(self.cmd)
        self.hold = hold
