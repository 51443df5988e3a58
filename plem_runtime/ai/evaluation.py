"""Evaluating a policy through the real stack (``plem eval``): N episodes against a robot
launched with ``simulator:=mujoco``, each from the same reset pose, judged by the scene's
success check, one bag per episode.

An episode:

1. **Reset.** The arm is braked (BRAKED, at rest, brakes on), then the simulation is put back
   at its start (``plem/<robot>/rt_driver/sim/reset``: the arm at its initial pose, the
   scene's objects where the scene file puts them). The episode waits until
   ``joint_states`` show the start pose (the ``initial`` of every joint that
   ``rt_driver/joint_limits`` reports) and a simulated state newer than the reset arrives.
2. **Run.** TRAJECTORY mode, the bag started, then ``ai/start`` with the policy: the AI
   server's runner, the safety filter, the controller and the RT driver, unchanged. The
   episode ends when the success check holds, at its time limit, when the policy fails
   (the AI status ``error``) or when the arm faults.
3. **Stop.** ``ai/stop`` (the arm brakes within its limits and holds), the runner's last
   status (its chunks and the safety filter's rejections, counted from its ``ai/start``),
   the arm braked, the bag finalised.

The success check comes from the scene: ``<numeric name="success/<body>" data="x0 y0 z0 x1
y1 z1"/>``, which the RT driver puts in every ``SimState.success``; an episode succeeds when
every such body's origin (``SimState.objects``) is inside its box. A scene without one runs
every episode to its time limit and reports no success rate.

The caps (:data:`MAX_EPISODES`, :data:`MAX_EPISODE_S`) are ours: a mistyped ``-n 100000``
or a time limit of a day would hold the robot, and fill the disk with bags, for days.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.errors import BusTimeout, PlemError, UsageError, ZenohError

#: the most episodes one evaluation runs
MAX_EPISODES = 1000
#: s: the longest time limit of one episode
MAX_EPISODE_S = 600.0
#: rad (m): how close joint_states must be to the start pose after a reset
START_TOLERANCE = 1e-3
#: s: how long a simulated state is waited for before the robot is called not simulated
SIM_WAIT = 3.0
#: s between two looks at the simulated state while an episode runs
POLL = 0.02


@dataclass
class EvalConfig:
    robot: str
    policy: str
    params: dict[str, Any] = field(default_factory=dict)
    episodes: int = 10
    time_limit: float = 30.0  # s per episode
    out: Path | None = None  # the folder of the episodes' bags (None: no bags)
    fps: float = 30.0
    controller: str = "arm_controller"
    sensors: list[str] = field(default_factory=list)
    prompt: str | None = None

    def check(self) -> None:
        """Our caps and the options' ranges, before anything touches the robot."""
        if not 1 <= self.episodes <= MAX_EPISODES:
            raise UsageError(f"{self.episodes} episodes is out of range",
                             what=f"1 to {MAX_EPISODES} episodes",
                             why="Each episode holds the robot and writes a bag",
                             how=f"Give --episodes between 1 and {MAX_EPISODES}")
        if not (math.isfinite(self.time_limit) and 0 < self.time_limit <= MAX_EPISODE_S):
            raise UsageError(f"An episode time of {self.time_limit:g} s is out of range",
                             what=f"More than 0 and at most {MAX_EPISODE_S:g} s",
                             why="The time limit ends an episode the success check did not",
                             how="Give --time, e.g. --time 30")
        if not (math.isfinite(self.fps) and 0 < self.fps <= 1000):
            raise UsageError(f"--fps {self.fps:g} is out of range", what="0 < fps <= 1000",
                             why="The policy is asked for actions at this rate",
                             how="For example --fps 30")
        out = self.out
        if out is not None and out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise UsageError(f"{out} is not an empty folder", what="--out naming a new (or "
                             "empty) folder for the episodes' bags",
                             why="An evaluation never mixes its bags with others' or "
                                 "overwrites them", how="Give a new folder")


@dataclass
class Episode:
    index: int
    result: str  # success | time_limit | policy_error | fault
    time_s: float  # from ai/start to the end
    reset_s: float = 0.0  # from the brake to ai/start: braked, reset, at the start pose
    chunks: int = 0
    actions: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    policy_errors: int = 0
    bag: str | None = None
    start_objects: dict[str, list[float]] = field(default_factory=dict)
    end_objects: dict[str, list[float]] = field(default_factory=dict)
    detail: str = ""

    @property
    def success(self) -> bool:
        return self.result == "success"


@dataclass
class Summary:
    robot: str
    policy: str
    episodes: list[Episode]
    success_check: dict[str, list[float]]

    def as_dict(self) -> dict:
        n = len(self.episodes)
        rejected: dict[str, int] = {}
        for e in self.episodes:
            for k, v in e.rejected.items():
                rejected[k] = rejected.get(k, 0) + v
        wins = sum(e.success for e in self.episodes)
        return {
            "robot": self.robot, "policy": self.policy, "success_check": self.success_check,
            "episodes": n, "successes": wins,
            "success_rate": (wins / n if n else 0.0) if self.success_check else None,
            "rejected": rejected, "rejected_total": sum(rejected.values()),
            "mean_time_s": sum(e.time_s for e in self.episodes) / n if n else 0.0,
            "mean_reset_s": sum(e.reset_s for e in self.episodes) / n if n else 0.0,
            "per_episode": [{**asdict(e), "success": e.success} for e in self.episodes]}


def inside(objects: dict[str, list[float]], regions: dict[str, list[float]]) -> bool:
    """Every region's body inside its box (and at least one region)."""
    if not regions:
        return False
    for body, box in regions.items():
        pose = objects.get(body)
        if pose is None or len(pose) < 3 or len(box) != 6:
            return False
        if not all(box[i] <= pose[i] <= box[i + 3] for i in range(3)):
            return False
    return True


class Evaluator:
    """Runs the episodes of ``config`` on the robot ``client`` reaches (a RobotClient, whose
    session the bags subscribe with too); ``log`` prints what is not an error."""

    def __init__(self, client, config: EvalConfig, log=print) -> None:
        self.client, self.config, self.log = client, config, log
        self.bus = client.bus
        self.sim: m.SimState | None = None
        self.status: m.AiStatus | None = None
        self.bus.subscribe(keys.SIM_STATE, self._on_sim)
        self.bus.subscribe(keys.AI_STATUS, self._on_status)
        self.start_pose: dict[str, float] = {}
        self.regions: dict[str, list[float]] = {}
        #: this run's reset was answered: the robot is a simulation (a fault may be cleared)
        self.proven = False

    def _on_sim(self, msg: m.SimState) -> None:
        self.sim = msg

    def _on_status(self, msg: m.AiStatus) -> None:
        self.status = msg

    # checks ------------------------------------------------------------------------------
    def connect(self) -> None:
        """The robot up, simulated in physics, its start pose and its success check."""
        robot = self.config.robot
        try:
            self.client.joint_state(timeout=5.0)
        except BusTimeout:
            raise PlemError(f"Robot '{robot}' is not up", what="A running robot (its "
                            f"joint_states on {self.bus.key(keys.JOINT_STATES)})",
                            why="No joint state arrived within 5 s (not launched, another "
                                "router, or another robot name)",
                            how=f"Launch it: plem-launch robot_name:={robot} simulator:=mujoco "
                                "scene:=table_cube (and give --connect for another router)") \
                from None
        sim = self._sim_after(0.0, SIM_WAIT)
        if sim is None:
            raise self._not_simulated(f"no simulated state on {self.bus.key(keys.SIM_STATE)} "
                                      f"within {SIM_WAIT:g} s")
        self.regions = {b: list(box) for b, box in sim.success.items()}
        try:
            limits = self.bus.request(keys.JOINT_LIMITS, m.EmptyRequest(), timeout=5.0)
        except ZenohError as exc:
            raise PlemError(f"Robot '{robot}' does not say its start pose", what="The RT "
                            "driver's joint_limits (each joint's initial position)",
                            why=exc.why, how="Check the robot (`plem monitor`)") from None
        self.start_pose = {j.name: j.initial for j in limits.joints}

    def _not_simulated(self, why: str) -> PlemError:
        robot = self.config.robot
        return PlemError(f"Robot '{robot}' is not simulated in physics",
                         what="A robot launched with simulator:=mujoco: plem eval resets "
                              "its simulation between episodes and judges the simulated scene",
                         why=f"It answers, but {why}: it runs the kinematic simulator or "
                             "real hardware",
                         how=f"Launch it with plem-launch robot_name:={robot} "
                             "simulator:=mujoco scene:=table_cube (or your scene file)")

    def _sim_after(self, stamp: float, timeout: float) -> m.SimState | None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            sim = self.sim
            if sim is not None and sim.stamp > stamp:
                return sim
            time.sleep(0.01)
        return None

    # the arm ---------------------------------------------------------------------------
    def brake(self, timeout: float = 15.0) -> None:
        """BRAKED, once the arm is at rest. A FAULT is acknowledged only once this run's own
        reset has shown the robot simulated (an episode's fault: the next one starts from the
        reset); a fault found before that, and any ESTOP, are the operator's to acknowledge:
        a state on sim/state is anyone's to publish, and no tool clears a real arm's fault
        or emergency stop."""
        deadline = time.monotonic() + timeout
        reply = None
        while time.monotonic() < deadline:
            state = self.client.robot_state()
            if state.mode is m.RobotMode.ESTOP or (state.mode is m.RobotMode.FAULT and
                                                   not self.proven):
                raise PlemError(
                    f"Robot '{self.config.robot}' is in {state.mode.value}",
                    what="An arm that is not in FAULT or ESTOP before plem eval starts, and "
                         "no ESTOP during it",
                    why=f"{state.mode.value}: {state.fault_text or 'no text'}",
                    how="Acknowledge it yourself once it is safe (RobotClient(robot)."
                        "set_mode('BRAKED', reset=True)), then run plem eval again")
            reply = self.client.set_mode(m.RobotMode.BRAKED,
                                         reset=state.mode is m.RobotMode.FAULT)
            if reply.accepted:
                return
            time.sleep(0.2)
        raise PlemError(f"Robot '{self.config.robot}' does not brake", what="BRAKED, the "
                        "arm at rest with its brakes on, before the simulation is reset",
                        why=f"The RT driver refused for {timeout:g} s: "
                            f"{reply.reason if reply else 'no reply'}",
                        how="Check the robot (`plem monitor`); an ESTOP needs the operator")

    def reset(self) -> dict[str, list[float]]:
        """The simulation back at its start; returns the scene's objects there."""
        asked = time.time()
        deadline = time.monotonic() + 5.0
        while True:  # BRAKED is granted at rest; the brakes close a moment later
            try:
                reply = self.bus.request(keys.SIM_RESET, m.EmptyRequest(), timeout=10.0)
            except BusTimeout:
                raise self._not_simulated(
                    f"nothing answers {self.bus.key(keys.SIM_RESET)}") from None
            if reply.ok or "brakes" not in reply.reason or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        if reply.ok:
            self.proven = True
        else:
            raise PlemError("The simulation refused the reset", what="The arm and the "
                            "scene back at their start", why=reply.reason,
                            how="Check the robot (`plem monitor`)")
        names = list(self.start_pose)
        deadline = time.monotonic() + 10.0
        while True:
            js = self.client.joint_state(newer_than=asked)
            pos = dict(zip(js.name, js.position))
            off = max((abs(pos.get(n, math.inf) - self.start_pose[n]) for n in names),
                      default=0.0)
            if off <= START_TOLERANCE:
                break
            if time.monotonic() > deadline:
                raise PlemError("The arm is not at its start pose after the reset",
                                what=f"joint_states within {START_TOLERANCE:g} of the "
                                     "initial positions", why=f"{off:.4g} away after 10 s",
                                how="Check the robot (`plem monitor`)")
            time.sleep(0.01)
        sim = self._sim_after(js.stamp, 5.0)
        return dict(sim.objects) if sim is not None else {}

    def trajectory_mode(self) -> None:
        asked = time.time()
        reply = self.client.set_mode(m.RobotMode.TRAJECTORY)
        if not reply.accepted:
            raise PlemError("The robot refused TRAJECTORY mode", what="TRAJECTORY: the "
                            "policy moves the arm through the controller", why=reply.reason,
                            how="Check the robot (`plem monitor`)")
        deadline = time.monotonic() + 10.0
        while not self.client.robot_state(newer_than=asked).accepting_commands:
            if time.monotonic() > deadline:
                raise PlemError("The robot does not accept commands", what="TRAJECTORY "
                                "mode, accepting commands", why="Not within 10 s",
                                how="Check the robot (`plem monitor`)")
            time.sleep(0.01)

    # the policy --------------------------------------------------------------------------
    def start_policy(self) -> float:
        """``ai/start``; returns the time it was asked (the runner's statuses after it are
        this episode's). A refusal (an unknown policy, bad parameters) is the user's."""
        c = self.config
        asked = time.time()
        try:
            ack = self.bus.request(keys.AI_START, m.AiStartRequest(
                policy=c.policy, params=c.params, fps=c.fps, controller=c.controller,
                sensors=list(c.sensors), prompt=c.prompt), timeout=15.0)
        except BusTimeout:
            raise PlemError(f"Robot '{c.robot}' runs no AI server", what="An AI server "
                            f"answering {self.bus.key(keys.AI_START)}",
                            why="Nothing answered within 15 s",
                            how="Launch the robot with its AI server (ai_server:=true, the "
                                "default) and its controller manager") from None
        if not ack.ok:
            raise PlemError(f"The AI server refused policy '{c.policy}'",
                            what="A policy the AI server hosts or a policy type installed "
                                 "there (plem.policies), with valid parameters",
                            why=ack.reason or "no reason given",
                            how="Check --policy and --params (a hosted name, or a type such "
                                "as replay, remote_zenoh, remote_openpi)")
        return asked

    def stop_policy(self) -> m.AiStatus | None:
        """``ai/stop``; returns the runner's last status (its counts for this episode)."""
        asked = time.time()
        try:
            self.bus.request(keys.AI_STOP, m.EmptyRequest(), timeout=15.0)
        except ZenohError as exc:
            self.log(f"ai/stop: {exc.title}")
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            st = self.status
            # the stopped runner's own last word (a starved one's status before the stop
            # would miss the counts of its last moments)
            if st is not None and st.stamp >= asked and st.state == "stopped":
                return st
            time.sleep(0.01)
        return self.status

    # an episode --------------------------------------------------------------------------
    def episode(self, index: int) -> Episode:
        from plem_runtime.recordings.bag_recorder import BagRecorder

        c = self.config
        began = time.monotonic()
        self.brake()
        start_objects = self.reset()
        self.trajectory_mode()
        bag = c.out / f"episode_{index:03d}" if c.out is not None else None
        recorder = BagRecorder(self.bus.session, c.robot, bag) if bag is not None else None
        result, detail, status = "time_limit", "", None
        try:
            asked = self.start_policy()
            t0 = time.monotonic()
            reset_s = t0 - began
            result, detail = self._watch(asked, t0)
            elapsed = time.monotonic() - t0
            status = self.stop_policy()
            self.brake()
        except BaseException:
            if recorder is not None:  # an evaluation stopped: no bag of half an episode
                recorder.discard()
            raise
        if recorder is not None:
            recorder.close()
        sim = self._sim_after(0.0, 1.0)
        return Episode(
            index=index, result=result, time_s=round(elapsed, 3), detail=detail,
            reset_s=round(reset_s, 3),
            chunks=status.chunks if status else 0,
            actions=status.actions_executed if status else 0,
            rejected=dict(status.rejected) if status else {},
            policy_errors=status.policy_errors if status else 0,
            bag=str(bag) if bag is not None else None, start_objects=start_objects,
            end_objects=dict(sim.objects) if sim is not None else {})

    def _watch(self, asked: float, t0: float) -> tuple[str, str]:
        """Until the success check holds, the time limit, a policy error or a fault."""
        while True:
            sim, st = self.sim, self.status
            if sim is not None and sim.stamp > asked and inside(sim.objects, self.regions):
                return "success", ""
            if st is not None and st.stamp > asked and st.state == "error":
                return "policy_error", st.last_error
            rs = self.client.robot_state()
            if rs.mode in (m.RobotMode.FAULT, m.RobotMode.ESTOP) and rs.stamp > asked:
                return "fault", f"{rs.mode.value} {getattr(rs.fault, 'name', rs.fault)}"
            if time.monotonic() - t0 >= self.config.time_limit:
                return "time_limit", ""
            time.sleep(POLL)

    def run(self, on_episode=None) -> Summary:
        """Every episode in turn (``on_episode(episode)`` after each); the arm braked at the
        end, also when interrupted."""
        self.config.check()
        self.connect()
        created = self.config.out is not None and not self.config.out.exists()
        if self.config.out is not None:
            self._check_out()
        done: list[Episode] = []
        try:
            for k in range(1, self.config.episodes + 1):
                done.append(self.episode(k))
                if on_episode is not None:
                    on_episode(done[-1])
        except BaseException:
            try:
                self.bus.request(keys.AI_STOP, m.EmptyRequest(), timeout=5.0)
                self.client.set_mode(m.RobotMode.BRAKED)
            except Exception:
                pass
            if created and not done:
                try:
                    self.config.out.rmdir()  # nothing in it: nothing left behind
                except OSError:
                    pass
            raise
        return Summary(robot=self.config.robot, policy=self.config.policy, episodes=done,
                       success_check=self.regions)

    def _check_out(self) -> None:
        out = self.config.out
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"Cannot create {out}", what="A folder for the episodes' bags",
                             why=exc.strerror or str(exc), how="Give another --out") from None
