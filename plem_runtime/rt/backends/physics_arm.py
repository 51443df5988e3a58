"""The physics-simulated arm (``backend: mujoco``, ``plem-launch simulator:=mujoco``):
MuJoCo steps the model that plem_runtime.sim.physics_model made from the package's URDF,
at the driver's rate, in real time.

The same contract as the kinematic arm (rt.backends.sim), with physics behind it:

- ``read_state(now)`` steps the physics up to ``now`` (the driver's clock) with the last
  command, and returns the joints' position, velocity and effort; the effort is the
  actuator's force on the joint (``qfrc_actuator``), so it carries gravity, and it saturates
  at the URDF's effort limit;
- ``write_command(position, hold)`` sets each joint's position servo to ``position`` and its
  velocity servo to the command's rate (the commands are one period apart); ``hold`` puts the
  brakes on: the joints stay where they were when the brakes closed, whatever pushes them
  (the effort is then the torque that holds the link);
- ``set_compliant(True)`` (FREEDRIVE) takes the servos' gains away: gravity stays
  compensated, and only a contact (or a test's ``push``) moves the arm;
- ``restore`` and ``state``/``resume_state``: a restarted driver resumes where the arm and
  the scene's objects were;
- faults for tests (``inject``): ``stuck_joint``, ``encoder_jump``, ``communication_loss`` as
  the kinematic arm, and ``push`` (``amount`` N m or N on a joint, until ``clear``).

The physics never runs ahead of the clock, and never more than :data:`MAX_STEPS` steps in one
read: after a stall of the loop (or on a machine whose step is slower than the period, which
``connect`` measures and logs) the simulation falls behind real time rather than stall the
loop further, and says so (``behind_s``, a warning at most every 10 s).

Calls from other threads (``inject``, ``snapshot``, ``request_reset``) only set or copy
plain values; every MuJoCo call is made from the loop.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Sequence

from plem_runtime.rt.backends import BackendError, BackendState
from plem_runtime.sim.physics_model import mujoco_module, success_regions

log = logging.getLogger("plem.rt.physics")

#: The most physics steps one read makes (at 1 kHz: 20 ms of simulated time).
MAX_STEPS = 20
#: s between two "behind real time" warnings.
WARN_EVERY = 10.0
#: Every how many steps the snapshot the camera renders is refreshed.
SNAPSHOT_EVERY = 10


class MujocoArm:
    simulated = True  # (rt.backends.simulated: its simulator calls are served)

    def __init__(self, joints, params: dict | None = None) -> None:
        params = dict(params or {})
        self.mujoco = mujoco = mujoco_module()
        # MuJoCo's warnings (an unstable step, which it answers by resetting the state) into
        # the log, not into a MUJOCO_LOG.TXT in whatever folder the driver runs in
        mujoco.set_mju_user_warning(lambda text: log.warning("MuJoCo: %s", text.strip()))
        path = params.get("model")
        if not path:
            raise BackendError("backend mujoco needs its model (the 'model' parameter, "
                               "written by plem-launch simulator:=mujoco)")
        try:
            self.model = mujoco.MjModel.from_xml_path(str(path))
        except Exception as exc:
            raise BackendError(f"the MuJoCo model {path} cannot be loaded: {exc}") from None
        self.period = float(params.get("period", 0.001))
        self.model.opt.timestep = self.period
        # an unstable step is ours to report (_diverged): MuJoCo's own answer resets the whole
        # simulation to the model's qpos0 (the URDF's zero, not the start pose) and its clock
        # to 0, which the driver reads as the arm jumping there
        self.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
        self._unstable = tuple(int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS,
                                                mujoco.mjtWarning.mjWARN_BADQVEL,
                                                mujoco.mjtWarning.mjWARN_BADQACC))
        self._unstable_count = 0
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.names = [j.name for j in joints]
        self.qadr = [int(m.joint(n).qposadr[0]) for n in self.names]
        self.dadr = [int(m.joint(n).dofadr[0]) for n in self.names]
        self.pos_act = [int(m.actuator(f"{n}/position").id) for n in self.names]
        self.vel_act = [int(m.actuator(f"{n}/velocity").id) for n in self.names]
        self.kp = [float(m.actuator_gainprm[a][0]) for a in self.pos_act]
        self.kv = [float(m.actuator_gainprm[a][0]) for a in self.vel_act]
        n = len(self.names)
        for i, j in enumerate(joints):
            self.data.qpos[self.qadr[i]] = float(j.initial)
        mujoco.mj_forward(m, self.data)
        self.cmd = [float(self.data.qpos[a]) for a in self.qadr]
        self.cmd_v = [0.0] * n
        self.brake = list(self.cmd)  # where the brakes hold each joint
        self.hold = True
        self.compliant = False
        self.stuck: set[int] = set()
        self._stuck_at: dict[int, float] = {}
        self.offset = [0.0] * n
        self.push = [0.0] * n
        self.comm_lost = False
        self.connected = False
        self.t: float | None = None  # the driver's clock at the simulated time
        self.behind_s = 0.0  # simulated time dropped to keep up with the clock
        self._warned = -math.inf
        self._steps = 0
        self._reset = False
        self._initial = self.data.qpos.copy()
        # the state at the start of the read, to go back to (copied into, every read), and
        # MuJoCo's warning counts (a view: read live, under a microsecond)
        self._good_qpos, self._good_act = self.data.qpos.copy(), self.data.act.copy()
        self._warnings = self.data.warning.number
        #: the scene's free objects: body -> the address of its free joint's qpos
        self.free_bodies = {m.body(int(m.jnt_bodyid[k])).name or f"body{m.jnt_bodyid[k]}":
                            int(m.jnt_qposadr[k]) for k in range(m.njnt)
                            if m.jnt_type[k] == mujoco.mjtJoint.mjJNT_FREE}
        #: the scene's success regions (body -> [x0, y0, z0, x1, y1, z1]): plem eval's check
        self.success = {b: [float(v) for v in (*lo, *hi)]
                        for b, (lo, hi) in success_regions(mujoco, m).items()}
        #: (wall time, simulated time, qpos): what the camera renders, refreshed by the loop
        self.snapshot: tuple[float, float, list[float]] = (time.time(), 0.0,
                                                             self.data.qpos.tolist())
        self.step_cost = 0.0  # s, measured at connect

    # set up ---------------------------------------------------------------------------
    def connect(self) -> None:
        self.step_cost = self._measure_step()
        if self.step_cost > self.period:
            log.warning("a MuJoCo step takes %.2f ms, more than the driver's period of %.2f "
                        "ms: the simulation will fall behind real time", self.step_cost * 1e3,
                        self.period * 1e3)
        else:
            log.info("MuJoCo: %d bodies, step %.0f us (period %.0f us)", self.model.nbody,
                     self.step_cost * 1e6, self.period * 1e6)
        self.connected = True

    def _measure_step(self) -> float:
        scratch = self.mujoco.MjData(self.model)
        scratch.qpos[:] = self.data.qpos
        scratch.ctrl[:] = 0.0
        costs = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(20):
                self.mujoco.mj_step(self.model, scratch)
            costs.append((time.perf_counter() - t0) / 20)
        return sorted(costs)[len(costs) // 2]

    def disconnect(self) -> None:
        self.connected = False

    # what a restart keeps -------------------------------------------------------------
    def positions(self) -> list[float]:
        return [float(self.data.qpos[a]) for a in self.qadr]

    def restore(self, positions: Sequence[float]) -> None:
        """Resume with the joints at ``positions``, at rest."""
        m = self.model
        for i, x in enumerate(list(positions)[:len(self.qadr)]):
            lo, hi = m.jnt_range[m.joint(self.names[i]).id] if \
                m.jnt_limited[m.joint(self.names[i]).id] else (-math.inf, math.inf)
            self.data.qpos[self.qadr[i]] = min(max(float(x), lo), hi)
            self.data.qvel[self.dadr[i]] = 0.0
        self.mujoco.mj_forward(m, self.data)
        self.cmd = self.positions()
        self.brake = list(self.cmd)
        self.cmd_v = [0.0] * len(self.cmd)
        self._stuck_at = {}  # a stuck joint sticks where it now is (not back where it was)

    def state(self) -> dict[str, Any]:
        """The whole simulated state (the scene's objects too), for the next driver."""
        return {"nq": int(self.model.nq), "qpos": self.data.qpos.tolist(),
                "qvel": self.data.qvel.tolist()}

    def resume_state(self, state: dict[str, Any]) -> bool:
        """Resume ``state`` (from :meth:`state`), when it fits this model."""
        qpos, qvel = state.get("qpos"), state.get("qvel")
        if state.get("nq") != self.model.nq or not isinstance(qpos, list) or \
                not isinstance(qvel, list) or len(qpos) != self.model.nq or \
                len(qvel) != self.model.nv or \
                not all(isinstance(x, (int, float)) and math.isfinite(x) for x in qpos + qvel):
            return False
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        self.restore([qpos[a] for a in self.qadr])
        return True

    def request_reset(self) -> None:
        """Put the arm and the scene back at the start (``plem eval``), at the loop's next
        read. The caller (the RT driver) only asks with the brakes on."""
        self._reset = True

    def _apply_reset(self) -> None:
        self._reset = False
        self.data.qpos[:] = self._initial
        self.data.qvel[:] = 0.0
        self.data.act[:] = 0.0
        self.restore([self._initial[a] for a in self.qadr])
        # at once, not at the next tenth step: the state published after the reset's reply
        # showed the last episode's end (the cube still in its success region)
        self.snapshot = (time.time(), float(self.data.time), self.data.qpos.tolist())

    # faults -----------------------------------------------------------------------------
    def inject(self, kind: str, joint: int = 0, amount: float = 0.5) -> str:
        if kind not in ("clear", "communication_loss") and not 0 <= joint < len(self.names):
            raise IndexError(f"joint {joint} is not one of 0..{len(self.names) - 1}")
        if kind == "stuck_joint":
            self.stuck = self.stuck | {joint}  # replaced, never changed: the loop iterates it
        elif kind in ("encoder_jump", "push") and not math.isfinite(amount):
            raise ValueError(f"{kind} needs a finite amount (rad, or N m or N)")
        elif kind == "encoder_jump":
            self.offset[joint] += amount
        elif kind == "push":
            self.push[joint] = float(amount)
        elif kind == "communication_loss":
            self.comm_lost = True
        elif kind == "clear":
            self.stuck = set()
            self._stuck_at = {}
            self.offset = [0.0] * len(self.offset)
            self.push = [0.0] * len(self.push)
            self.comm_lost = False
        else:
            raise ValueError(f"unknown fault kind {kind!r} (stuck_joint, encoder_jump, push, "
                             "communication_loss, clear)")
        return kind

    # the loop's calls -----------------------------------------------------------------
    def set_compliant(self, on: bool) -> None:
        """FREEDRIVE: no servo gains (gravity stays compensated), or the servos again, from
        wherever the arm was left."""
        m = self.model
        self.compliant = bool(on)
        for i, (pa, va) in enumerate(zip(self.pos_act, self.vel_act)):
            kp, kv = (0.0, 0.0) if on else (self.kp[i], self.kv[i])
            m.actuator_gainprm[pa][0], m.actuator_biasprm[pa][1] = kp, -kp
            m.actuator_gainprm[va][0], m.actuator_biasprm[va][2] = kv, -kv
        self.cmd = self.positions()
        self.cmd_v = [0.0] * len(self.cmd)

    def _step(self) -> None:
        d = self.data
        stuck = self.stuck
        for i in stuck:  # a stuck joint stays where it stuck
            if i not in self._stuck_at:
                self._stuck_at[i] = float(d.qpos[self.qadr[i]])
        for i, (pa, va, da) in enumerate(zip(self.pos_act, self.vel_act, self.dadr)):
            lock = self.brake[i] if self.hold else self._stuck_at.get(i)
            d.ctrl[pa] = self.cmd[i] if lock is None else lock
            d.ctrl[va] = self.cmd_v[i] if lock is None else 0.0
            d.qfrc_applied[da] = self.push[i]
        self.mujoco.mj_step(self.model, d)
        for i, (qa, da) in enumerate(zip(self.qadr, self.dadr)):
            lock = self.brake[i] if self.hold else self._stuck_at.get(i)
            if lock is not None:  # the brake: the joint does not move
                d.qpos[qa] = lock
                d.qvel[da] = 0.0
        self._steps += 1
        if self._steps % SNAPSHOT_EVERY == 0:
            self.snapshot = (time.time(), float(d.time), d.qpos.tolist())

    def _advance(self, now: float) -> None:
        if self._reset:
            self._apply_reset()
        if self.t is None:
            self.t = now
            return
        steps = int((now - self.t) / self.period + 1e-9)
        # at most a period's worth of stepping, as connect measured a step: 20 steps slower
        # than the period made every cycle 20 periods long
        cap = MAX_STEPS if self.step_cost <= self.period / MAX_STEPS else \
            max(1, int(self.period / self.step_cost))
        if steps > cap:
            dropped = (steps - cap) * self.period
            self.behind_s += dropped
            self.t += dropped
            steps = cap
            if now - self._warned > WARN_EVERY:
                self._warned = now
                log.warning("the simulation is %.3f s behind real time in all (a stall of "
                            "the loop, or a step slower than the period)", self.behind_s)
        if not steps:
            return
        d, w, (bad_qpos, bad_qvel, bad_qacc) = self.data, self._warnings, self._unstable
        self._good_qpos[:], self._good_act[:], good_time = d.qpos, d.act, d.time
        for _ in range(steps):
            self._step()
        self.t += steps * self.period
        count = int(w[bad_qpos] + w[bad_qvel] + w[bad_qacc])
        if count != self._unstable_count:
            self._unstable_count = count
            self._diverged(self._good_qpos, self._good_act, good_time)

    def _diverged(self, qpos, act, sim_time: float) -> None:
        """An unstable step (NaN, or a huge value, in the state): the simulation goes back
        to where it was at this read's start, at rest, the servos holding the arm there, and
        the read is an error (the driver's COMMUNICATION_LOSS fault). A push that caused it
        causes it again, every read, until it is cleared."""
        d, mujoco = self.data, self.mujoco
        # (MuJoCo's counts are kept: it logs the first of each kind only, not one a cycle)
        said = [str(mujoco.mjtWarning(w)).rsplit(".", 1)[-1] for w in self._unstable
                if self._warnings[w]]
        d.qpos[:], d.act[:], d.time = qpos, act, sim_time
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        mujoco.mj_forward(self.model, d)
        self.cmd = self.positions()
        self.cmd_v = [0.0] * len(self.cmd)
        self.snapshot = (time.time(), float(d.time), d.qpos.tolist())
        raise BackendError(f"the physics went unstable ({', '.join(said)}): the simulation "
                           "was put back where it was one read earlier, at rest")

    def read_state(self, now: float) -> BackendState:
        if self.comm_lost:
            raise BackendError("simulated communication loss")
        self._advance(now)
        d = self.data
        return BackendState([float(d.qpos[a]) + o for a, o in zip(self.qadr, self.offset)],
                            [float(d.qvel[a]) for a in self.dadr],
                            [float(d.qfrc_actuator[a]) for a in self.dadr])

    def write_command(self, position: Sequence[float], hold: bool) -> None:
        if self.comm_lost:
            raise BackendError("simulated communication loss")
        position = [float(x) for x in position]
        if hold and not self.hold:
            self.brake = self.positions()  # the brakes close where the arm is
        if hold or self.hold:
            self.cmd_v = [0.0] * len(position)
        else:
            self.cmd_v = [(p - c) / self.period for p, c in zip(position, self.cmd)]
        self.cmd = position
        self.hold = bool(hold)
