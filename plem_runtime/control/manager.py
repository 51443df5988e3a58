"""The controller manager: ros2_control's place. Hardware components with their lifecycle,
controllers with claimed interfaces, and the update loop read -> update -> write.

Pure of I/O except through the hardware plugins: the node (``nodes/controller_manager``)
owns the loop's timing and Zenoh; tests drive :meth:`ControllerManager.update` directly.

No exception leaves :meth:`ControllerManager.update`: a controller whose cycle raises ends
its goal ABORTED with the reason and brakes (``fail``); the loop goes on.

Hardware errors never kill the manager: a failing read or write puts the component through
on_error, the controllers using it are deactivated (their goals abort), the RT driver holds
the arm (its watchdog sees no more commands), and every :data:`RECOVERY_PERIOD` the component
is configured and activated again. When that succeeds (a restarted RT driver), the
controllers that were active come back once the arm rests, from where it is (see _let_go).
"""

from __future__ import annotations

import logging
import math
import queue
from dataclasses import dataclass, field

from plem_runtime.bus import messages as m
from plem_runtime.control.joint_trajectory_controller import Event, JointTrajectoryController
from plem_runtime.description.controllers_config import JTC_TYPE, ControllersConfig
from plem_runtime.errors import ComponentError
from plem_runtime.control.hardware import (
    CallbackReturn,
    HardwareError,
    HardwareInfo,
    HardwareState,
    Return,
    SystemInterface,
)
from plem_runtime.plan import LaunchPlan
from plem_runtime.plugins import BUILTIN_HARDWARE, DEPRECATED_ALIASES, HARDWARE_GROUP, \
    load as load_plugin
from plem_runtime.rt.modes import STOPPED_VELOCITY

log = logging.getLogger("plem.controller_manager")
RECOVERY_PERIOD = 0.5  # s between attempts to bring a failed hardware component back
#: cycles on end that a silenced component's joints must read under the stopped velocity
#: before a controller takes over there (one sample also reads zero at a turning point)
REST_CYCLES = 100


class HardwareComponent:
    """One plugin instance and its lifecycle state machine (transitions commented)."""

    def __init__(self, info: HardwareInfo, plugin: SystemInterface) -> None:
        self.info = info
        self.plugin = plugin
        self.state = HardwareState.UNCONFIGURED
        self.last_error = ""
        self.next_attempt = 0.0

    @property
    def name(self) -> str:
        return self.info.name

    def _call(self, method: str, *args) -> bool:
        try:
            result = getattr(self.plugin, method)(*args)
        except Exception as exc:  # a plugin's bug is an error of that component only
            self.last_error = f"{method} raised {type(exc).__name__}: {exc}"
            return False
        if result is CallbackReturn.SUCCESS or result is None:
            return True
        self.last_error = getattr(self.plugin, "last_error", "") or f"{method} returned {result}"
        return False

    def init(self) -> bool:
        if self._call("on_init", self.info):
            return True
        self.state = HardwareState.FINALIZED  # UNCONFIGURED -> FINALIZED (init failed)
        return False

    def bring_up(self) -> bool:
        """UNCONFIGURED -> INACTIVE -> ACTIVE; False (state kept) when a step fails."""
        if self.state is HardwareState.UNCONFIGURED:
            if not self._call("on_configure", self.state):
                return False
            self.state = HardwareState.INACTIVE  # UNCONFIGURED -> INACTIVE
        if self.state is HardwareState.INACTIVE:
            if not self._call("on_activate", self.state):
                return False
            self.state = HardwareState.ACTIVE  # INACTIVE -> ACTIVE
        return self.state is HardwareState.ACTIVE

    def fail(self, reason: str) -> None:
        """ACTIVE -> (on_error) -> UNCONFIGURED, or FINALIZED if on_error fails."""
        self.last_error = reason
        previous = self.state
        self.state = HardwareState.ERROR
        if self._call("on_error", previous):
            self.state = HardwareState.UNCONFIGURED  # ERROR -> UNCONFIGURED
        else:
            self.state = HardwareState.FINALIZED  # ERROR -> FINALIZED

    def shutdown(self) -> None:
        if self.state is HardwareState.ACTIVE:
            self._call("on_deactivate", self.state)
            self.state = HardwareState.INACTIVE  # ACTIVE -> INACTIVE
        if self.state is not HardwareState.FINALIZED:
            self._call("on_shutdown", self.state)
            self.state = HardwareState.FINALIZED  # <any> -> FINALIZED


def _reason(exc: Exception) -> str:
    """A hardware error's text; another exception (a plugin's defect) says what it was,
    even when its text itself raises."""
    try:
        text = str(exc)
    except Exception:
        text = "(its text could not be formatted)"
    return text if isinstance(exc, HardwareError) else f"{type(exc).__name__}: {text}"


def load_hardware_plugin(name: str):
    if name in DEPRECATED_ALIASES:
        new = DEPRECATED_ALIASES[name]
        log.warning("hardware plugin %s is deprecated; using %s", name, new)
        name = new
    cls = load_plugin(HARDWARE_GROUP, name, "hardware")
    return cls


@dataclass
class Switch:
    activate: list[str]
    deactivate: list[str]
    strict: bool
    reply: queue.SimpleQueue = field(default_factory=queue.SimpleQueue)


class ControllerManager:
    def __init__(self, plan: LaunchPlan, config: ControllersConfig, *,
                 plugin_loader=None) -> None:
        """``plugin_loader(name) -> class`` finds hardware plugins (the plem.hardware entry
        points by default; tests hand in their own)."""
        self.plan = plan
        self.config = config
        self.update_rate = float(config.update_rate)
        joints = {j.name: j for j in plan.joints}
        self.hardware: list[HardwareComponent] = []
        loader = plugin_loader or load_hardware_plugin
        for hw in plan.hardware:
            cls = loader(hw.plugin)
            self.hardware.append(HardwareComponent(
                HardwareInfo.from_plan(hw, plan.robot_name, plan.joints), cls()))
        self.controllers: dict[str, JointTrajectoryController] = {}
        for name, cfg in config.controllers.items():
            if cfg.type != JTC_TYPE:
                continue
            missing = [j for j in cfg.joints if j not in joints]
            if missing:
                raise ComponentError(
                    f"Controller '{name}' names joints the robot does not have",
                    what="controllers.yaml joints are URDF joints",
                    why=f"Unknown: {', '.join(missing)}", how="Fix controllers.yaml")
            self.controllers[name] = JointTrajectoryController(cfg, joints, self.update_rate)
        self.want_active: set[str] = set(self.controllers)  # what should run when possible
        self.switches: queue.SimpleQueue[Switch] = queue.SimpleQueue()
        self.state: dict[str, float] = {}
        self.command: dict[str, float] = {}
        self.owner: dict[str, HardwareComponent] = {}
        self._owners_of: dict[str, list[HardwareComponent]] = {}  # controller -> components
        self._last_crash: dict[str, str] = {}  # controller -> the last exception, logged once
        #: hardware written nothing since a controller let go of it moving (see _let_go)
        self._silenced: set[HardwareComponent] = set()
        self._let_go_why: dict[str, str] = {}
        self._reported: dict[str, str] = {}  # component -> the bring-up error logged last
        self._rest: dict[HardwareComponent, int] = {}  # cycles on end its joints at rest
        self._prev_pos: dict[str, float] = {}  # (a joint without a velocity state)
        #: every joint's velocity state (start); None when one has none: never idle, as
        #: its motion would not be seen
        self._velocity_keys: list[str] | None = None

    # start / stop ----------------------------------------------------------------------------
    def start(self) -> None:
        for hw in self.hardware:
            if not hw.init():
                raise ComponentError(
                    f"Hardware '{hw.name}' ({hw.info.plugin}) failed to initialise",
                    what="on_init of the hardware plugin succeeds", why=hw.last_error,
                    how="Check the <ros2_control> block and the plugin")
            self.state.update(hw.plugin.state)
            self.command.update(hw.plugin.command)
            for key in list(hw.plugin.state) + list(hw.plugin.command):
                self.owner[key] = hw
        velocities = [f"{j.name}/velocity" for j in self.plan.joints]
        self._velocity_keys = velocities if all(k in self.state for k in velocities) else None
        for name, ctrl in self.controllers.items():
            missing = [k for k in ctrl.command_interfaces + ctrl.state_interfaces
                       if k not in self.owner]
            if missing:
                raise ComponentError(
                    f"Controller '{name}' needs interfaces the hardware does not offer",
                    what="Its command_interfaces and state_interfaces exist in <ros2_control>",
                    why=f"Missing: {', '.join(missing)}",
                    how="Add them to the ros2_control xacro or change controllers.yaml")

    def stop(self) -> list[Event]:
        events = []
        for ctrl in self.controllers.values():
            if ctrl.active:
                events += ctrl.deactivate("the controller manager is shutting down")
        for hw in self.hardware:
            hw.shutdown()
        for ctrl in self.controllers.values():
            ctrl.release()
        return events

    @property
    def all_active(self) -> bool:
        return all(hw.state is HardwareState.ACTIVE for hw in self.hardware) and \
            all(self.controllers[n].active for n in self.want_active)

    def idle(self) -> bool:
        """Whether there is nothing to command, after a cycle: every component is the RT
        driver's, active and taking no commands (BRAKED, ESTOP, a fault); every controller
        wanted active is, with no goal, no braking, nothing in its inbox; no switch waits,
        nothing was let go of, and no joint moves. The loop may then wait longer between
        cycles (nodes/controller_manager's idle period): what it writes the driver ignores,
        and the driver itself watches the arm at its own rate. Never raises (it runs in the
        loop, outside update's guard): a defect says not idle, the loop keeps its rate."""
        try:
            return self._idle()
        except Exception:  # noqa: BLE001 - (a plugin's accepting_commands, say)
            return False

    def _idle(self) -> bool:
        if not self.switches.empty() or self._silenced:
            return False
        for hw in self.hardware:
            if not self._ignores_commands(hw):
                return False
        for name, ctrl in self.controllers.items():
            if ctrl.active is not (name in self.want_active) or ctrl.goal is not None or \
                    ctrl.braking or not ctrl.inbox.empty():
                return False
        state = self.state
        velocities = self._velocity_keys
        return velocities is not None and \
            all(abs(state[k]) < STOPPED_VELOCITY for k in velocities)  # (NaN: moving)

    @staticmethod
    def _ignores_commands(hw: HardwareComponent) -> bool:
        """The RT driver's component, active, taking no commands in a mode other than
        TRAJECTORY (in TRAJECTORY, its watchdog holding waits for fresh commands)."""
        return hw.state is HardwareState.ACTIVE and hw.info.plugin == BUILTIN_HARDWARE and \
            hw.plugin.mode != "TRAJECTORY" and not hw.plugin.accepting_commands()[0]

    # the loop --------------------------------------------------------------------------------
    def _hardware_of(self, ctrl: JointTrajectoryController) -> list[HardwareComponent]:
        """The components a controller's interfaces belong to (fixed once configured:
        computed once per controller)."""
        found = self._owners_of.get(ctrl.name)
        if found is None:
            found = self._owners_of[ctrl.name] = list(
                {self.owner[k] for k in ctrl.command_interfaces + ctrl.state_interfaces})
        return found

    def _recover(self, now: float, events: list[Event]) -> None:
        for hw in self.hardware:
            if hw.state is HardwareState.ACTIVE or hw.state is HardwareState.FINALIZED:
                continue
            if now < hw.next_attempt:
                continue
            hw.next_attempt = now + RECOVERY_PERIOD
            if not hw.bring_up():
                if hw.last_error != self._reported.get(hw.name):  # once per reason
                    log.error("hardware '%s' cannot be brought up (retried every %g s):\n%s",
                              hw.name, RECOVERY_PERIOD, hw.last_error)
                self._reported[hw.name] = hw.last_error
            else:
                log.info("hardware '%s' active", hw.name)
                hw.last_error = ""
                self._reported.pop(hw.name, None)
                try:
                    hw.plugin.read(now, 0.0)
                    self.state.update(hw.plugin.state)
                except Exception:  # HardwareError, or a plugin's defect: read() says next
                    pass

    def _fail(self, hw: HardwareComponent, reason: str, events: list[Event], now: float) -> None:
        log.error("hardware '%s' error: %s; deactivating its controllers and holding",
                  hw.name, reason)
        for ctrl in self.controllers.values():
            if ctrl.active and hw in self._hardware_of(ctrl):
                # (after its recovery, the arm may be anywhere: a controller takes over from
                # where it then rests, never from the failure's command)
                events += self._let_go(ctrl, f"hardware error: {reason}")
        self._silenced.add(hw)
        hw.fail(reason)
        hw.next_attempt = now + RECOVERY_PERIOD

    def update(self, now: float, idle: bool = False) -> list[Event]:
        """One cycle: read, update the controllers, write. Never raises: a defect outside
        the per-controller and per-component guards (a recovery, a switch) aborts every
        active goal with its reason, and nothing is written this cycle (the RT driver's
        watchdog brakes the arm if it lasts). ``idle`` (the loop waited before this cycle,
        :meth:`idle`): nothing is written to a component that still takes no commands, so
        that the first command after TRAJECTORY comes from a cycle that read it, with the
        next one a period later (written from an older view, it stood 10 ms before the
        next: the driver braked it as stale and learned a 10 ms interval)."""
        try:
            return self._update(now, idle)
        except Exception as exc:
            return self._update_raised(exc)

    def _update_raised(self, exc: Exception) -> list[Event]:
        reason = _reason(exc)
        if reason != self._last_crash.get(""):
            log.error("the controller manager's cycle raised", exc_info=exc)
        self._last_crash[""] = reason
        events: list[Event] = []
        for ctrl in self.controllers.values():
            if ctrl.active:
                events += self._let_go(ctrl, f"controller manager: {reason}")
        return events

    def _let_go(self, ctrl: JointTrajectoryController, reason: str) -> list[Event]:
        """``ctrl`` stops commanding while the arm may move: its goal ends ABORTED with the
        reason, it is deactivated, and its hardware is written nothing until a controller
        activates on it, from where the arm then rests. Meanwhile the RT driver's watchdog
        brakes the arm within the limits from its own stream. (A command frozen where a
        moving arm was, velocity zeroed, is reached past and back: the arm went 0.7 rad
        back.) Never raises."""
        try:
            events = ctrl.deactivate(reason)
        except Exception:
            events = []
        ctrl.active = False
        hws = self._hardware_of(ctrl)
        for other in self.controllers.values():  # the component is silent for them too
            if other.active and any(hw in hws for hw in self._hardware_of(other)):
                events += self._let_go(other, f"controller '{ctrl.name}' on the same "
                                              f"hardware let go of the arm ({reason})")
        for hw in hws:
            self._silenced.add(hw)
            self._rest[hw] = 0
            for key in hw.plugin.command:  # no feedforward left anywhere to be written
                if key.endswith(("/velocity", "/acceleration")):
                    hw.plugin.command[key] = 0.0
                    if key in self.command:
                        self.command[key] = 0.0
        if self._let_go_why.get(ctrl.name) != reason:  # once per reason
            log.warning("controller '%s' let go of the arm (%s); its hardware is not "
                        "written until a controller is active again, at rest", ctrl.name,
                        reason)
        self._let_go_why[ctrl.name] = reason
        return events

    def _moving(self, ctrl: JointTrajectoryController) -> bool:
        """Whether an active controller commands or sees motion (its command's velocity, or
        the velocity it last read): no key lookups, it runs each cycle while BRAKED."""
        return any(abs(v) >= STOPPED_VELOCITY for v in ctrl.desired_v) or \
            any(abs(v) >= STOPPED_VELOCITY for v in ctrl.actual_v)

    def _at_rest(self, ctrl: JointTrajectoryController) -> bool:
        """Its joints' measured velocities under the RT driver's stopped velocity: where a
        controller may start commanding (its first command is where the arm is, at rest;
        on a moving arm the RT driver would reach it past and back)."""
        hws = self._hardware_of(ctrl)
        if any(hw in self._silenced for hw in hws):
            # taking over a component let go of: all its joints at rest for REST_CYCLES
            return all(self._rest.get(hw, 0) >= REST_CYCLES for hw in hws)
        state = self.state
        return all(abs(state.get(f"{j}/velocity", 0.0)) < STOPPED_VELOCITY
                   for j in ctrl.joints)

    def _track_rest(self, period: float) -> None:
        """Count, for each silenced component, the cycles on end its joints read at rest
        (a joint without a velocity state: from its position's change)."""
        state = self.state
        for hw in self._silenced:
            still = hw.state is HardwareState.ACTIVE
            for key in hw.plugin.command:
                if not still:
                    break
                if not key.endswith("/position"):
                    continue
                joint = key[:-len("/position")]
                p = state.get(key)
                v = state.get(f"{joint}/velocity")
                if v is None:
                    q = self._prev_pos.get(joint)
                    v = (p - q) / period if p is not None and q is not None else math.inf
                    if p is not None:
                        self._prev_pos[joint] = p
                still = abs(v) < STOPPED_VELOCITY  # (NaN: not still)
            self._rest[hw] = self._rest.get(hw, 0) + 1 if still else 0

    def _take_over(self, hws: list[HardwareComponent]) -> None:
        """A controller activates on silenced components: their commands start where the
        arm rests (not where it was when they were let go of: it braked further on)."""
        state = self.state
        for hw in hws:
            if hw not in self._silenced:
                continue
            self._silenced.discard(hw)
            for key in hw.plugin.command:
                if key.endswith("/position") and key in state and key in self.command:
                    self.command[key] = state[key]
                elif key.endswith(("/velocity", "/acceleration")) and key in self.command:
                    self.command[key] = 0.0

    def _update(self, now: float, idle: bool = False) -> list[Event]:
        events: list[Event] = []
        period = 1.0 / self.update_rate
        self._recover(now, events)
        for hw in self.hardware:
            if hw.state is not HardwareState.ACTIVE:
                continue
            try:
                ok = hw.plugin.read(now, period)
            except Exception as exc:  # HardwareError, or a plugin's defect: its error alone
                self._fail(hw, _reason(exc), events, now)
                continue
            if ok is Return.ERROR:
                self._fail(hw, "read returned ERROR", events, now)
                continue
            self.state.update(hw.plugin.state)
        self._track_rest(period)
        self._apply_switches(events)
        silenced: set[HardwareComponent] = set()
        for name, ctrl in self.controllers.items():
            hws = self._hardware_of(ctrl)
            try:
                if not ctrl.active:
                    if name in self.want_active and self._at_rest(ctrl) and \
                            all(hw.state is HardwareState.ACTIVE for hw in hws):
                        self._take_over(hws)
                        ctrl.activate(self.state)
                        log.info("controller '%s' active", name)
                    continue
                reasons = [hw.plugin.accepting_commands() for hw in hws]
                accepting = next((r for r in reasons if not r[0]), (True, ""))
                if not accepting[0] and self._moving(ctrl):
                    # the hardware stopped taking commands mid-move (the RT driver's
                    # watchdog holds, a fault): it brakes the arm itself, and the
                    # controller's next command (where the arm was) would send it back
                    events += self._let_go(ctrl, f"the hardware stopped accepting commands "
                                                 f"({accepting[1]})")
                    silenced.update(hws)
                    continue
                events += ctrl.update(now, self.state, self.command, accepting)
            except Exception as exc:  # a defect: never out of the loop
                events += self._crashed(name, ctrl, exc)
                # its command this cycle is not one: not written. A controller that
                # raises every cycle so sends none, and the RT driver's watchdog brakes
                # the arm within the limits (a frozen command with its velocity
                # feedforward, re-sent each cycle, swung the arm +-0.2 rad for ever)
                silenced.update(hws)
        for hw in self.hardware:
            if hw.state is not HardwareState.ACTIVE or hw in silenced:
                continue
            if hw in self._silenced:
                if hw.info.plugin == BUILTIN_HARDWARE:
                    continue  # the RT driver brakes from its own stream (no new command)
                self._hold_where_it_is(hw, now, period, events)
                continue
            if idle and self._ignores_commands(hw):
                continue
            plugin_cmd = hw.plugin.command
            for key in plugin_cmd:
                plugin_cmd[key] = self.command[key]
            self._write(hw, now, period, events)
        return events

    def _write(self, hw: HardwareComponent, now: float, period: float,
               events: list[Event]) -> None:
        """The plugin's write; any exception or ERROR is that component's error."""
        try:
            ok = hw.plugin.write(now, period)
        except Exception as exc:
            self._fail(hw, _reason(exc), events, now)
            return
        if ok is Return.ERROR:
            self._fail(hw, "write returned ERROR", events, now)

    def _hold_where_it_is(self, hw: HardwareComponent, now: float, period: float,
                          events: list[Event]) -> None:
        """A silenced component without the RT driver behind it (mock hardware, a vendor's
        plugin): written every cycle still, as a plugin expects, with its measured
        positions and no velocity (a velocity-mode drive would keep its last one): its own
        drive stops it there."""
        cmd = hw.plugin.command
        for key in cmd:
            if key.endswith("/position"):
                if key in self.state:
                    cmd[key] = self.state[key]
            elif key.endswith(("/velocity", "/acceleration")):
                cmd[key] = 0.0
        self._write(hw, now, period, events)

    def _crashed(self, name: str, ctrl: JointTrajectoryController, exc: Exception
                 ) -> list[Event]:
        """A controller's cycle raised: its goal ends ABORTED with the reason and it brakes
        (``fail``), its feedforward is zeroed; logged once per reason. Never raises."""
        reason = _reason(exc)
        if reason != self._last_crash.get(name):
            log.error("controller '%s' raised in its cycle", name, exc_info=exc)
        self._last_crash[name] = reason
        if ctrl.goal is None:
            # braking (or holding) is what raised: it cannot stop the arm itself
            return self._let_go(ctrl, f"internal error: {reason}")
        try:
            events = ctrl.fail(reason)  # the goal ABORTED, and it brakes from the next cycle
        except Exception:
            return self._let_go(ctrl, f"internal error: {reason}")
        ctrl.hold_command(self.command)
        return events

    # switching (other threads ask, the loop applies) --------------------------------------
    def request_switch(self, activate: list[str], deactivate: list[str], strict: bool,
                       timeout: float = 2.0, wake=None) -> m.Ack:
        """Queue a switch for the loop and wait for its answer (``wake()``, once queued:
        an idle loop's wait is cut short)."""
        sw = Switch(activate, deactivate, strict)
        self.switches.put(sw)
        if wake is not None:
            wake()
        try:
            return sw.reply.get(timeout=timeout)
        except queue.Empty:
            return m.Ack(ok=False, reason="the control loop did not answer in time")

    def _apply_switches(self, events: list[Event]) -> None:
        if self.switches.empty():  # the common case, without raising Empty every cycle
            return
        while True:
            try:
                sw = self.switches.get_nowait()
            except queue.Empty:
                return
            unknown = [n for n in sw.activate + sw.deactivate if n not in self.controllers]
            if unknown and sw.strict:
                sw.reply.put(m.Ack(ok=False, reason=f"unknown controller(s): "
                                                    f"{', '.join(unknown)}"))
                continue
            claimed = {k for n, c in self.controllers.items()
                       if c.active and n not in sw.deactivate for k in c.command_interfaces}
            conflicts, blocked = [], set()
            for name in sw.activate:
                ctrl = self.controllers.get(name)
                if ctrl is None or ctrl.active:
                    continue
                clash = claimed.intersection(ctrl.command_interfaces)
                if clash:
                    blocked.add(name)
                    conflicts.append(f"{name} needs {', '.join(sorted(clash))}, claimed by "
                                     "an active controller")
                else:
                    claimed.update(ctrl.command_interfaces)
            if conflicts and sw.strict:
                sw.reply.put(m.Ack(ok=False, reason="; ".join(conflicts)))
                continue
            for name in sw.deactivate:
                if name in self.controllers:
                    self.want_active.discard(name)
                    ctrl = self.controllers[name]
                    if ctrl.active and self._moving(ctrl):
                        events += self._let_go(ctrl, "deactivated by a switch while moving")
                    elif ctrl.active:  # at rest: its last command holds the arm there
                        events += ctrl.deactivate("deactivated by a switch")
                        ctrl.hold_command(self.command)
                        log.info("controller '%s' inactive", name)
            for name in sw.activate:
                if name in self.controllers and name not in blocked:
                    self.want_active.add(name)
            sw.reply.put(m.Ack(ok=True, reason="; ".join(conflicts)))

    # listings ------------------------------------------------------------------------------
    def list_controllers(self) -> m.ListControllersReply:
        return m.ListControllersReply(controllers=[
            m.ControllerInfo(name=n, type=c.type, state="active" if c.active else "inactive",
                             claimed_interfaces=c.command_interfaces if c.active else [],
                             required_command_interfaces=c.command_interfaces,
                             required_state_interfaces=c.state_interfaces)
            for n, c in self.controllers.items()])

    def list_hardware(self) -> m.ListHardwareReply:
        claimed = {k for c in self.controllers.values() if c.active
                   for k in c.command_interfaces}
        comps = [m.HardwareComponentInfo(name=hw.name, plugin=hw.info.plugin,
                                         state=hw.state.value) for hw in self.hardware]
        cmds = [m.InterfaceInfo(name=k, available=self.owner[k].state is HardwareState.ACTIVE,
                                claimed=k in claimed) for k in self.command]
        states = [m.InterfaceInfo(name=k, available=self.owner[k].state is HardwareState.ACTIVE)
                  for k in self.state]
        return m.ListHardwareReply(components=comps, command_interfaces=cmds,
                                   state_interfaces=states)
