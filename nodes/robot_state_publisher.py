"""The robot_state_publisher process: ROS2's ``robot_state_publisher``, over Zenoh.

    python -m nodes.robot_state_publisher --plan /tmp/wim_launch_<ts>/plan.json

It reads the expanded URDF named in the plan and publishes, with the key catalogue's types:

- ``robot_description``: the URDF, once, and latched (a queryable answers a late
  subscriber, as a transient-local topic would);
- ``tf_static``: the fixed joints' transforms, once, latched the same way;
- ``tf``: the moving joints' transforms, computed from every ``joint_states`` sample, at
  most ``publish_frequency`` times a second (ROS2's parameter and its default, 20 Hz; 0:
  every sample). A joint whose position is not finite is left out of the message, the
  others sent, and the reason logged once (a 1e308 mimic multiplier stopped all of tf with
  a traceback 20 times a second).

It is a component of its own, so that it can be switched off (``robot_state_publisher:=
false``) and so that it costs the RT path nothing: it only subscribes to joint_states, as
any monitor does. The bridge carries the three to ROS tools as ``/robot_description``,
``/tf`` and ``/tf_static``.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import Bus, decode_sample
from plem_runtime.description.urdf_model import UrdfError, parse_urdf
from plem_runtime.errors import ComponentError
from plem_runtime.launch.node_runtime import NodeContext, run_node
from plem_runtime.launch.node_scope import NodeScope
from plem_runtime.plan import load_config
from plem_runtime.motion.robot_state import RobotStateModel

NAME = "robot_state_publisher"


class Params(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    publish_frequency: float = 20.0  # Hz, at most (0: every joint_states sample)

    def check(self) -> None:
        if not self.publish_frequency >= 0:  # NaN too
            raise ValueError(f"publish_frequency is {self.publish_frequency}: a rate in Hz, "
                             "0 or more (20 is ROS2's default; 0: every joint state)")


def work(ctx: NodeContext) -> int:
    plan, log = ctx.plan, ctx.log
    params = load_config(Params, ctx.params, where=NAME)
    try:
        urdf = Path(plan.urdf_file).read_text()
        model, _ = parse_urdf(urdf, file=plan.urdf_file)
    except UrdfError as exc:
        f = exc.findings[0]
        raise ComponentError(f.title, what=f.what, why=f.why, how=f.how, file=f.file) from None
    except OSError as exc:
        raise ComponentError("Cannot read the robot description", what="The plan's URDF",
                             why=str(exc), how="Re-run plem-launch") from None
    robot = RobotStateModel(model)
    started = time.time()
    description = m.RobotDescription(stamp=started, urdf=urdf)
    static = m.TfMessage(stamp=started, transforms=robot.static)
    period = 1.0 / params.publish_frequency if params.publish_frequency > 0 else 0.0
    with Bus.for_plan(plan, NAME) as bus, NodeScope(bus, log) as scope:
        scope.serve(keys.ROBOT_DESCRIPTION_QUERY, lambda req: description)
        scope.serve(keys.TF_STATIC_QUERY, lambda req: static)
        bus.publish(keys.ROBOT_DESCRIPTION, description)
        bus.publish(keys.TF_STATIC, static)
        tf = bus.publisher(keys.TF)
        last = [0.0]
        lock = threading.Lock()
        said: set[tuple[str, str]] = set()  # (joint or failure, why): each said once

        def say_once(what: str, why: str) -> None:
            if (what, why) not in said and len(said) < 1000:
                said.add((what, why))
                log.warning("%s left out of tf: %s (said once)", what, why)

        def on_sample(sample) -> None:
            now = time.monotonic()
            with lock:  # one sample at a time, at most publish_frequency a second
                if period and now - last[0] < period * 0.95:
                    return  # before decoding: most of 100 Hz cost nothing
                msg = decode_sample(sample, keys.JOINT_STATES)
                if msg is None:
                    return  # someone else's bytes
                last[0] = now
                positions = dict(zip(msg.name, msg.position))
                try:
                    transforms = robot.transforms(positions)
                except Exception as exc:  # never a traceback 20 times a second
                    say_once("this joint state", f"{type(exc).__name__}: {exc}")
                    return
                for joint, why in robot.left_out.items():  # one joint, not all of tf
                    say_once(f"joint '{joint}'", why)
                tf.put(m.encode(m.TfMessage(stamp=msg.stamp, transforms=transforms)))

        scope.token(keys.ALIVE, component=NAME)
        log.info("robot_state_publisher for '%s': %d fixed, %d moving joints (%s), tf at "
                 "most %s while anyone listens", model.name, len(robot.static),
                 len(robot.moving), ", ".join(robot.moving_joints),
                 f"{params.publish_frequency:g} Hz" if period else "every joint state")
        follow_while_listened(ctx, bus, on_sample)
    return 0


def follow_while_listened(ctx: NodeContext, bus: Bus, on_sample) -> None:
    """joint_states subscribed (raw samples: the rate check comes before decoding) only
    while a subscriber matches tf: with nobody listening, this process receives nothing
    (it cost 2 % of a core at rest, and kept joint_states heard, so built, in the RT
    driver). A tf subscriber that appears gets its first transform within a joint_states
    period or two. Until the stop, seen at once."""
    wake = threading.Event()
    bus.on_listened(keys.TF, wake.set)  # (a wake-up: the state is read below)
    threading.Thread(target=lambda: (ctx.stop.wait(), wake.set()), name="rsp-stop",
                     daemon=True).start()
    sub = None
    try:
        while not ctx.stop.is_set():
            wake.clear()  # (before the read: a change after it wakes the wait)
            listened = bus.listened(keys.TF)
            if listened and sub is None:
                sub = bus.session.declare_subscriber(bus.key(keys.JOINT_STATES), on_sample)
            elif not listened and sub is not None:
                sub.undeclare()
                sub = None
            wake.wait()
    finally:
        if sub is not None:
            sub.undeclare()


def main(argv: list[str] | None = None) -> int:
    return run_node(NAME, argv, work)


if __name__ == "__main__":
    sys.exit(main())
