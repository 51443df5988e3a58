"""``plem record``, ``plem reindex``, ``plem plot`` and ``plem play``: recordings a robotics
tool opens (rosbag2, MCAP storage; :mod:`plem_runtime.recordings`), and what one does with
them here.

``plem record`` subscribes to the robot's keys and writes them as the ROS2 topics
robot_state_publisher, ros2_control and rcl would publish
(:mod:`plem_runtime.recordings.bag_recorder`, which ``plem eval`` uses for its bags too).
"""

from __future__ import annotations

import math
import os
import signal
import time
from datetime import datetime
from pathlib import Path

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.description.controllers_config import DEFAULT_CONTROLLER
from plem_runtime.errors import BusTimeout, NotFoundError, PlemError, UsageError

#: s between the points ``plem play`` sends (the recording is sampled at this spacing)
PLAY_SPACING = 0.02


def add_parser(sub) -> None:
    from plem_runtime.cli.client_options import add_client_options

    p = sub.add_parser("record", help="record a robot to a rosbag2 (MCAP): joint states, "
                                      "controller state, tf, camera frames, diagnostics, logs")
    p.add_argument("robot")
    add_client_options(p)
    p.add_argument("--out", "-o", help="the bag folder to create (default "
                                       "rosbag2_<date>-<time>, as ros2 bag record names it)")
    p.add_argument("--duration", type=float, default=0.0, help="s to record (0: until Ctrl-C)")
    p.set_defaults(run=run_record)

    p = sub.add_parser("reindex", help="recover a recording that was killed (no "
                                       "metadata.yaml): every complete record is kept")
    p.add_argument("bag", help="the bag folder")
    p.set_defaults(run=run_reindex)

    p = sub.add_parser("plot", help="plot a recording: commanded vs actual, error, RT jitter")
    p.add_argument("file", help="a `plem record` bag folder (or an older .jsonl recording)")
    p.add_argument("--out", required=True, help="the PNG to write")
    p.set_defaults(run=run_plot)

    p = sub.add_parser("play", help="replay a recording's joint trajectory on a robot "
                                    "(TRAJECTORY mode, through the controller, within limits)")
    p.add_argument("file", help="a `plem record` bag folder (or an older .jsonl recording)")
    p.add_argument("--robot", help="the robot (default: the one recorded)")
    add_client_options(p)
    p.add_argument("--controller", default=DEFAULT_CONTROLLER,
                   help=f"the joint trajectory controller (default {DEFAULT_CONTROLLER})")
    p.add_argument("--speed", type=float, default=1.0,
                   help="time scale: 0.5 plays at half speed (default 1)")
    p.set_defaults(run=run_play)


# --- record ------------------------------------------------------------------------------------
def _default_out() -> Path:
    return Path(datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))


def run_record(args) -> int:
    from plem_runtime.recordings.bag_files import check_new
    from plem_runtime.recordings.bag_recorder import BagRecorder
    from plem_runtime.bus.session import check_robot
    from plem_runtime.cli.client_options import client_session

    check_robot(args.robot)  # a/b made a valid key of robot a
    out = Path(args.out) if args.out else _default_out()
    if out.suffix == ".jsonl":
        raise UsageError(f"plem record writes a rosbag2 folder, not {out.name}",
                         what="--out naming the bag folder to create (MCAP storage)",
                         why="Recordings are rosbag2 bags since 0.1 (JSONL ones still plot "
                             "and play)", how=f"For example: --out {out.stem}")
    check_new(out)
    robot = args.robot
    # the session first: a record that cannot reach the robot leaves no bag folder behind
    session = client_session(args)
    recorder = None
    try:
        recorder = BagRecorder(session, robot, out)
        _record(recorder, args.duration, out)
        recorder.stop()
        recorder.drain()
        if not recorder.counts.get("/joint_states"):
            raise NotFoundError(f"Nothing recorded from robot '{robot}'",
                                what="joint_states from a running robot",
                                why="No sample arrived (wrong robot name, router, or role)",
                                how="Check `plem list` and --connect")
        recorder.close()
    except BaseException:
        if recorder is not None and not recorder.closed:
            if recorder.counts.get("/joint_states"):
                recorder.close()  # an error after some messages: keep them, finalised
            else:
                recorder.discard()  # nothing recorded: no folder left behind
        raise
    finally:
        if recorder is not None:
            recorder.stop()
        session.close()
    total = sum(recorder.counts.values())
    lost = f"; {recorder.dropped} samples dropped (the writer fell behind)" \
        if recorder.dropped else ""
    print(f"recorded {total} messages to {out}: " + ", ".join(
        f"{t} {n}" for t, n in sorted(recorder.counts.items())) + lost)
    return 0


def _record(recorder, duration: float, out: Path) -> None:
    """What arrives until Ctrl-C, SIGTERM, SIGHUP or ``duration`` s."""
    stop = {"flag": False}

    def on_signal(signum, frame) -> None:
        stop["flag"] = True
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGHUP, on_signal)
    print(f"recording robot '{recorder.robot}' to {out} (rosbag2, MCAP); Ctrl-C to stop",
          flush=True)
    start = time.monotonic()
    try:
        while not stop["flag"] and not (duration and time.monotonic() - start >= duration):
            recorder.drain()
            time.sleep(0.02)
    except KeyboardInterrupt:
        pass


def run_reindex(args) -> int:
    from plem_runtime.recordings.bag_files import reindex

    folder = Path(args.bag)
    kept, counts, truncated = reindex(folder)
    cut = " (the file ended where the kill cut it; every record before is kept)" if truncated \
        else ""
    print(f"recovered {sum(counts.values())} messages into {folder}{cut}: " + ", ".join(
        f"{t} {n}" for t, n in sorted(counts.items())))
    print(f"the original is kept in {kept}; remove it once you have checked the result")
    return 0


# --- plot ----------------------------------------------------------------------------------------
def run_plot(args) -> int:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlemError("plem plot needs matplotlib", what="matplotlib installed",
                        why="It is an optional extra",
                        how="pip install matplotlib (the plot extra: pip install '.[plot]' in "
                            "a checkout)") from None
    from plem_runtime.recordings.recording import load_recording

    rec = load_recording(Path(args.file))
    panels = plot_recording(rec, Path(args.out), plt)
    print(f"wrote {args.out}: {', '.join(panels)}")
    return 0


def period_jitter_us(js: list[dict], rate: float) -> list[float]:
    """Each joint_states interval minus the whole RT periods it spans, in us. A JSONL
    recording carries the cycle count; a bag does not (JointState has no field for it), so
    the periods are the interval rounded to whole cycles (exact while |jitter| < half a
    period)."""
    out = []
    for a, b in zip(js, js[1:]):
        dt = b["msg"]["stamp"] - a["msg"]["stamp"]
        dc = (b["msg"]["cycle"] - a["msg"]["cycle"]) if "cycle" in b["msg"] and \
            "cycle" in a["msg"] else round(dt * rate)
        if dc > 0:
            out.append((dt - dc / rate) * 1e6)
    return out


def plot_recording(rec: dict, out: Path, plt) -> list[str]:
    js = rec["joint_states"]
    t0 = js[0]["msg"]["stamp"]
    names = js[0]["msg"]["name"]
    n = len(names)
    fig, axes = plt.subplots(n + 2, 1, figsize=(10, 2.2 * (n + 2)), squeeze=False)
    axes = axes[:, 0]
    titles = []
    cmd = rec["command"]
    for j, name in enumerate(names):
        ax = axes[j]
        ax.plot([r["msg"]["stamp"] - t0 for r in js], [r["msg"]["position"][j] for r in js],
                label="actual", lw=1.2)
        pts = [(r["msg"]["stamp"] - t0, r["msg"]["desired"][r["msg"]["joint_names"].index(name)])
               for r in cmd if name in r["msg"]["joint_names"]]
        if pts:
            ax.plot(*zip(*pts), ".", ms=2, label="commanded")
        ax.set_title(f"{name}: commanded vs actual")
        ax.set_ylabel("rad")
        ax.legend(loc="upper right", fontsize=7)
        titles.append(ax.get_title())
    ax = axes[n]
    ax.sharex(axes[0])  # the error on the same time axis as the joints
    for j, name in enumerate(names):
        pts = [(r["msg"]["stamp"] - t0,
                1e3 * r["msg"]["error"][r["msg"]["joint_names"].index(name)])
               for r in cmd if name in r["msg"]["joint_names"]]
        if pts:
            ax.plot(*zip(*pts), lw=1, label=name)
    ax.set_title("tracking error (commanded - actual)")
    ax.set_ylabel("mrad")
    if cmd:
        ax.legend(loc="upper right", fontsize=7, ncol=min(n, 6))
    titles.append(ax.get_title())
    ax = axes[n + 1]
    rate = rec["rt"][-1]["msg"]["rate_hz"] if rec["rt"] else 1000.0
    jitter = period_jitter_us(js, rate)
    if jitter:
        ax.hist(jitter, bins=60)
    ax.set_title("RT period jitter (joint_states stamps vs whole RT periods)")
    ax.set_xlabel("us")
    titles.append(ax.get_title())
    axes[n - 1].set_xlabel("s") if n else None
    fig.tight_layout()
    tmp = out.with_name(out.name + ".part.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, out)
    return titles


# --- play ----------------------------------------------------------------------------------------
def trajectory_points(js: list[dict], joints: list[str], speed: float,
                      spacing: float = PLAY_SPACING) -> list[m.TrajectoryPoint]:
    """The recorded joint states of ``joints`` as trajectory points at least ``spacing`` s
    apart (and the last one), times from the first sample scaled by 1/speed, velocities by
    speed. The first point comes :data:`PLAY_SPACING` after the start: the arm is there."""
    index = [js[0]["msg"]["name"].index(j) for j in joints]
    t0 = js[0]["msg"]["stamp"]
    picked, last = [], -math.inf
    for k, r in enumerate(js):
        t = r["msg"]["stamp"] - t0
        if t - last >= spacing or k == len(js) - 1:
            if k == len(js) - 1 and picked and t - last < 1e-6:
                continue
            picked.append({**r["msg"], "_k": k})
            last = t
    # velocities as recorded, accelerations by central differences of them (a quintic per
    # segment: acceleration continuous at every point, so the RT driver's jerk limit is not
    # asked to follow a step at each one)
    stamps = [r["msg"]["stamp"] for r in js]
    has_vel = all(len(r["msg"].get("velocity") or []) == len(r["msg"]["name"]) for r in js)
    points = []
    for msg in picked:
        k = msg["_k"]
        pos = [msg["position"][i] for i in index]
        if not has_vel:
            points.append(m.TrajectoryPoint(positions=pos, time_from_start=PLAY_SPACING +
                                            (msg["stamp"] - t0) / speed))
            continue
        lo, hi = max(k - 1, 0), min(k + 1, len(js) - 1)
        dt = stamps[hi] - stamps[lo]
        acc = [((js[hi]["msg"]["velocity"][i] - js[lo]["msg"]["velocity"][i]) / dt
                if dt > 0 else 0.0) * speed * speed for i in index]
        points.append(m.TrajectoryPoint(
            positions=pos, velocities=[msg["velocity"][i] * speed for i in index],
            accelerations=acc, time_from_start=PLAY_SPACING + (msg["stamp"] - t0) / speed))
    if points and points[-1].velocities is not None:  # come to rest at the end
        points[-1] = msgspec.structs.replace(points[-1], velocities=[0.0] * len(joints),
                                             accelerations=[0.0] * len(joints))
    return points


def fit_points(js: list[dict], joints: list[str], known: dict, speed: float
               ) -> tuple[float, list[m.TrajectoryPoint], str]:
    """The recording's points at ``speed``, or slower where the limits need it
    (:func:`plem_runtime.control.trajectory.fit_speed`), with the note saying why."""
    from plem_runtime.control.trajectory import fit_speed

    pts = trajectory_points(js, joints, 1.0)
    if len(pts) < 2:
        raise PlemError("The recording is too short to play", what="Joint states over time",
                        why=f"{len(pts)} point(s) once sampled every {PLAY_SPACING} s",
                        how="Record a longer run")
    fit, note = fit_speed(pts, joints, known, speed)
    return fit, trajectory_points(js, joints, fit), note


def run_play(args) -> int:
    from plem_runtime.client import RobotClient, controller_joints

    if not (0.01 <= args.speed <= 1.0) or not math.isfinite(args.speed):
        raise UsageError(f"--speed {args.speed} is out of range", what="A time scale in "
                         "[0.01, 1]", why="Faster than recorded could exceed the limits the "
                         "recording kept", how="For example --speed 0.5")
    from plem_runtime.recordings.recording import load_recording

    rec = load_recording(Path(args.file))
    robot = args.robot or rec["header"].get("robot", "")
    if not robot:
        raise UsageError("Which robot?", what="--robot NAME",
                         why=f"{args.file} does not say which robot it recorded",
                         how="Give --robot")
    js = rec["joint_states"]
    client = RobotClient(robot, connect=args.connect, config=args.config)
    goal = None
    try:
        info = next((c for c in client.list_controllers() if c.name == args.controller), None)
        if info is None:
            raise NotFoundError(f"No controller '{args.controller}' on robot '{robot}'",
                             what="A running joint trajectory controller",
                             why="list_controllers does not name it",
                             how="Check --controller and `plem monitor`")
        joints = controller_joints(info)
        missing = [j for j in joints if j not in js[0]["msg"]["name"]]
        if missing:
            raise PlemError(f"{args.file} does not fit robot '{robot}'",
                            what=f"Joint states of {', '.join(joints)}",
                            why=f"The recording lacks {', '.join(missing)} (it has "
                                f"{', '.join(js[0]['msg']['name'])})",
                            how="Play it on the robot it was recorded on (--robot)")
        state = client.robot_state()
        if state.mode != m.RobotMode.TRAJECTORY:
            raise PlemError(f"Robot '{robot}' is in {state.mode.value} mode",
                            what="TRAJECTORY mode: plem play moves the arm through the "
                                 "controller", why="The RT driver ignores commands in any "
                                                   "other mode",
                            how="Switch it to TRAJECTORY (the dashboard, the bridge's "
                                "set_mode, or RobotClient.set_mode) and run plem play again")
        limits = client.bus.request(keys.JOINT_LIMITS, m.EmptyRequest())
        speed, points, note = fit_points(js, joints, {j.name: j for j in limits.joints},
                                         args.speed)
        duration = points[-1].time_from_start
        print(f"playing {args.file} on '{robot}': {len(points)} points over {duration:.1f} s "
              f"(speed {speed:.3g}{note}); moving to the start first", flush=True)
        goal = client.move_to(dict(zip(joints, points[0].positions)), args.controller)
        _finish(goal, "the move to the recording's start", 120.0)
        goal = client.follow_joint_trajectory(joints, points, args.controller)
        _finish(goal, "the trajectory", duration + 60.0)
        goal = None
        print(f"played {len(points)} points ({duration:.1f} s): SUCCESSFUL")
        return 0
    except KeyboardInterrupt:
        if goal is not None and not goal.done:
            goal.cancel()  # the controller brakes within the limits and holds
        raise
    finally:
        client.close()


def _finish(goal, what: str, timeout: float) -> None:
    try:
        result = goal.result(timeout=timeout)
    except TimeoutError:
        raise BusTimeout(f"No result for {what}", what="The controller's result",
                         why=f"None came within {timeout:.0f} s",
                         how="Check the robot (`plem monitor`)") from None
    if result.error_code != 0 or result.status != m.GoalStatus.SUCCEEDED:
        slower = " or replay slower (--speed 0.5)" if "limit" in result.error_string else ""
        raise PlemError(f"{what[0].upper()}{what[1:]} did not succeed",
                        what="The controller accepting and finishing the goal",
                        why=f"{result.status.value} (error_code {result.error_code}): "
                            f"{result.error_string}",
                        how="See the reason" + slower)
