"""Operator tools over Zenoh: ``plem list``, ``echo``, ``hz``, ``monitor``, ``record``,
``plot``. They connect as clients to a robot's router (``--connect``, default
tcp/127.0.0.1:7447) or with a Zenoh config (``--config``, e.g. the security profile's
monitor.json5), and read every key through :mod:`plem_runtime.bus.keys`."""

from __future__ import annotations

import json
import os
import signal
import statistics
import sys
import threading
import time
from pathlib import Path

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import DEFAULT_ROUTER, client_connect, decode_sample, open_session
from plem_runtime.errors import PlemError, UsageError, ZenohError
from plem_runtime.bus.security import profile_robot


def _common(p) -> None:
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"a router to connect to (default {DEFAULT_ROUTER}); repeatable")
    p.add_argument("--config", metavar="FILE",
                   help="a Zenoh client config (JSON5), e.g. a security profile's "
                        "monitor.json5")


def _session(args):
    return open_session("client", connect=client_connect(args.connect, args.config),
                        user_config=args.config)


def _stop_on_signals():
    stop = {"flag": False}

    def handler(signum, frame):
        stop["flag"] = True
    signal.signal(signal.SIGTERM, handler)
    return stop


def add_parser(sub) -> None:
    p = sub.add_parser("list", help="the robots on the network and their components, once")
    _common(p)
    p.add_argument("--json", action="store_true")
    p.add_argument("--wait", type=float, default=1.5, help="s to listen (default 1.5)")
    p.set_defaults(run=run_list)

    p = sub.add_parser("echo", help="print the samples of a runtime key, decoded")
    p.add_argument("key", help="a key or key expression, e.g. plem/wim/joint_states")
    _common(p)
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--count", type=int, default=0, help="stop after N samples")
    p.add_argument("--timeout", type=float, default=0.0,
                   help="give up after S s without a sample (0: wait forever)")
    p.set_defaults(run=run_echo)

    p = sub.add_parser("hz", help="the rate and jitter of a stream")
    p.add_argument("key")
    _common(p)
    p.add_argument("--duration", type=float, default=0.0,
                   help="measure S s, print a summary and exit (0: every second, forever)")
    p.set_defaults(run=run_hz)

    p = sub.add_parser("monitor", help="a live view of a robot (or --once)")
    p.add_argument("robot", nargs="?", help="robot name (default: the first found)")
    _common(p)
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--json", action="store_true", help="with --once: as JSON")
    p.add_argument("--rate", type=float, default=4.0, help="refreshes per second (4)")
    p.add_argument("--wait", type=float, default=2.5,
                   help="with --once: at most S s to collect (2.5; the 1 Hz streams)")
    p.set_defaults(run=run_monitor)

    p = sub.add_parser("record", help="record joint states, commands and robot state (JSONL)")
    p.add_argument("robot")
    _common(p)
    p.add_argument("--out", required=True, help="the file to write (JSONL)")
    p.add_argument("--duration", type=float, default=0.0, help="s to record (0: until Ctrl-C)")
    p.set_defaults(run=run_record)

    p = sub.add_parser("plot", help="plot a recording: commanded vs actual, error, RT jitter")
    p.add_argument("file", help="a `plem record` file")
    p.add_argument("--out", required=True, help="the PNG to write")
    p.set_defaults(run=run_plot)
    add_restart_parser(sub)


# --- list ----------------------------------------------------------------------------------
def run_list(args) -> int:
    from plem_runtime.cli.monitor import Watch

    session = _session(args)
    try:
        watch = Watch(session, profile_robot(args.config))
        time.sleep(args.wait)
        robots = {}
        for r in watch.robots():
            watch.robot = r
            robots[r] = watch.snapshot()
        watch.close()
    finally:
        session.close()
    if args.json:
        print(json.dumps({r: s.get("components", []) for r, s in robots.items()}, indent=2))
        return 0
    if not robots:
        print("no robots found (is a router reachable? --connect tcp/<host>:7447)")
        return 1
    for robot, snap in robots.items():
        sup = snap.get("supervisor")
        print(f"{robot}" + (f"  (supervisor {sup['host']}, "
                            f"{'ready' if sup['ready'] else 'not ready'})" if sup else ""))
        for c in snap.get("components", []):
            print(f"  {c['name']:<19} {c['state']:<11} "
                  f"{'alive' if c['alive'] else 'no token'}")
    return 0


# --- echo / hz -----------------------------------------------------------------------------
def _valid(expr: str, what: str) -> str:
    """``expr`` if Zenoh takes it as a key expression, else a usage error (not a traceback)."""
    import zenoh

    try:
        zenoh.KeyExpr(expr)
    except Exception as exc:
        raise UsageError(f"'{expr}' is not a valid key", what=what,
                         why=str(exc).split(" at ")[0],
                         how="Use chunks separated by '/', with '*' or '**' only as whole "
                             "chunks, e.g. plem/wim/joint_states") from None
    return expr


def _resolve(expr: str):
    """The catalogue entry for a key (expression): wildcards match on the template."""
    _valid(expr, "A key from the catalogue (plem_runtime/bus/keys.py)")
    hit = keys.match(expr, kind="pub")
    if hit is None:
        probe = expr.replace("**", "x").replace("*", "x")
        hit = keys.match(probe, kind="pub")
    if hit is None:
        known = ", ".join(s.template for s in keys.CATALOGUE if s.kind == "pub")
        raise UsageError(f"'{expr}' is not a runtime key",
                         what="A key from the catalogue (plem_runtime/bus/keys.py)",
                         why=f"Streams: {known}",
                         how="For example: plem echo plem/wim/joint_states")
    return hit[0]


def run_echo(args) -> int:
    spec = _resolve(args.key)
    session = _session(args)
    seen = {"n": 0, "last": time.monotonic()}
    out = sys.stdout
    try:
        if spec.kind == "query":
            return _echo_query(session, spec, args)

        lock = threading.Lock()

        def on_sample(sample) -> None:
            try:
                msg = m.decode(sample.payload.to_bytes(), spec.message, spec.encoding)
                data = msgspec.to_builtins(msg)
            except (msgspec.DecodeError, msgspec.ValidationError) as exc:
                data = {"undecodable": str(exc)}
            line = json.dumps({"key": str(sample.key_expr), "data": data}) if args.json \
                else f"{sample.key_expr}: {json.dumps(data)}"
            with lock:  # exactly --count lines, even while the subscription winds down
                if args.count and seen["n"] >= args.count:
                    return
                seen["n"] += 1
                seen["last"] = time.monotonic()
                print(line, file=out, flush=True)

        sub = session.declare_subscriber(args.key, on_sample)
        stop = _stop_on_signals()
        while not stop["flag"] and not (args.count and seen["n"] >= args.count):
            if args.timeout and time.monotonic() - seen["last"] > args.timeout:
                raise ZenohError(f"No sample on {args.key}",
                                 what="A running component publishing it",
                                 why=f"Nothing arrived within {args.timeout:g} s (denied, or "
                                     "not published)",
                                 how="Check the robot (`plem list`) and the key")
            time.sleep(0.01)
        sub.undeclare()
    finally:
        session.close()
    return 0


def _echo_query(session, spec, args) -> int:
    payload = m.encode(spec.message(), spec.encoding) if spec.message else None
    replies = list(session.get(args.key, payload=payload, timeout=args.timeout or 3.0))
    if not replies:
        raise ZenohError(f"No reply from {args.key}", what="A component answering it",
                         why="Nothing answered (denied, or no such service)",
                         how="Check the robot (`plem list`) and your role")
    for reply in replies:
        if reply.ok is not None:
            data = msgspec.to_builtins(m.decode(reply.ok.payload.to_bytes(), spec.reply,
                                                spec.encoding))
            print(json.dumps(data) if args.json else f"{reply.ok.key_expr}: {json.dumps(data)}")
        else:
            print(f"error: {reply.err.payload.to_bytes().decode(errors='replace')}")
    return 0


def run_hz(args) -> int:
    _resolve(args.key)
    session = _session(args)
    stamps: list[float] = []
    try:
        sub = session.declare_subscriber(args.key, lambda s: stamps.append(time.monotonic()))
        start = time.monotonic()
        stop = _stop_on_signals()
        shown = 0
        while not stop["flag"]:
            time.sleep(0.1 if args.duration else 1.0)
            if args.duration and time.monotonic() - start >= args.duration:
                break
            if not args.duration:
                window = stamps[shown:]
                shown = len(stamps)
                print(_hz_line(window), flush=True)
        sub.undeclare()
    finally:
        session.close()
    if args.duration:
        print(_hz_line(stamps))
        return 0 if len(stamps) > 1 else 1
    return 0


def _hz_line(t: list[float]) -> str:
    if len(t) < 2:
        return "no samples"
    gaps = [b - a for a, b in zip(t, t[1:])]
    rate = (len(t) - 1) / (t[-1] - t[0])
    return (f"rate {rate:.1f} Hz  min {min(gaps) * 1e3:.2f} ms  max {max(gaps) * 1e3:.2f} ms  "
            f"jitter (std) {statistics.pstdev(gaps) * 1e3:.2f} ms  over {len(t)} samples")


# --- monitor -------------------------------------------------------------------------------
def run_monitor(args) -> int:
    from plem_runtime.cli.monitor import Watch, render_rich, render_text

    session = _session(args)
    watch = Watch(session, args.robot or profile_robot(args.config))
    try:
        if args.once or not sys.stdout.isatty():
            deadline = time.monotonic() + max(args.wait, 0.1)
            while time.monotonic() < deadline:
                snap = watch.snapshot()
                if all(snap.get(k) for k in ("robot", "joints", "robot_state", "supervisor",
                                             "rt", "controller")):
                    break
                time.sleep(0.05)
            snap = watch.snapshot()
            print(json.dumps(snap, indent=2) if args.json else render_text(snap))
            return 0 if snap.get("robot") else 1
        from rich.live import Live

        stop = _stop_on_signals()
        with Live(render_rich(watch.snapshot()), refresh_per_second=args.rate,
                  screen=False, transient=False) as live:
            while not stop["flag"]:
                time.sleep(1.0 / args.rate)
                live.update(render_rich(watch.snapshot()))
        return 0
    finally:
        watch.close()
        session.close()


# --- record / plot -------------------------------------------------------------------------
def run_record(args) -> int:
    out = Path(args.out)
    part = out.with_name(out.name + ".part")
    _valid(keys.JOINT_STATES.format(robot=args.robot), "A robot name (one key chunk)")
    streams = [("joint_states", keys.JOINT_STATES.format(robot=args.robot), keys.JOINT_STATES),
               ("robot_state", keys.ROBOT_STATE.format(robot=args.robot), keys.ROBOT_STATE),
               ("rt", keys.RT_DIAGNOSTICS.format(robot=args.robot), keys.RT_DIAGNOSTICS),
               ("command", keys.FJT_FEEDBACK.format(robot=args.robot, controller="*",
                                                     goal_id="*"), keys.FJT_FEEDBACK)]
    session = _session(args)
    counts = {name: 0 for name, _, _ in streams}
    try:
        try:
            f = part.open("w")
        except OSError as exc:
            raise PlemError(f"Cannot write {part}", what="A writable --out file",
                            why=exc.strerror or str(exc), how="Choose another path") from None
        lock = threading.Lock()
        f.write(json.dumps({"kind": "header", "robot": args.robot, "start": time.time(),
                            "version": 1}) + "\n")
        subs = []
        for name, expr, spec in streams:
            def on_sample(sample, name=name, spec=spec) -> None:
                msg = decode_sample(sample, spec)
                if msg is None:
                    return
                line = json.dumps({"kind": name, "t": time.time(),
                                   "msg": msgspec.to_builtins(msg)})
                with lock:
                    f.write(line + "\n")
                    counts[name] += 1
            subs.append(session.declare_subscriber(expr, on_sample))
        stop = _stop_on_signals()
        start = time.monotonic()
        try:
            while not stop["flag"] and not (args.duration and
                                            time.monotonic() - start >= args.duration):
                time.sleep(0.05)
        except KeyboardInterrupt:
            pass
        for s in subs:
            s.undeclare()
        with lock:
            f.flush()
            os.fsync(f.fileno())
            f.close()
        if counts["joint_states"] == 0:
            part.unlink(missing_ok=True)
            raise ZenohError(f"Nothing recorded from robot '{args.robot}'",
                             what="joint_states from a running robot",
                             why="No sample arrived (wrong robot name, router, or role)",
                             how="Check `plem list` and --connect")
        os.replace(part, out)  # the file appears whole, or not at all
    finally:
        session.close()
        part.unlink(missing_ok=True)
    print(f"recorded {counts['joint_states']} joint states, {counts['command']} commands, "
          f"{counts['robot_state']} robot states to {out}")
    return 0


def load_recording(path: Path) -> dict:
    rows: dict[str, list] = {"joint_states": [], "command": [], "robot_state": [], "rt": []}
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise PlemError(f"Cannot read {path}", what="A `plem record` file",
                        why=exc.strerror or str(exc), how="Check the path") from None
    types = {"joint_states": m.JointState, "command": m.TrajectoryFeedback,
             "robot_state": m.RobotState, "rt": m.LoopStats}  # as `plem record` wrote them
    header = None
    for n, line in enumerate(lines, 1):
        try:
            item = json.loads(line)
            kind = item.get("kind") if isinstance(item, dict) else None
            if kind in types:
                msgspec.convert(item.get("msg"), types[kind])  # every field the plot reads
        except (json.JSONDecodeError, msgspec.ValidationError) as exc:
            why = exc.msg if isinstance(exc, json.JSONDecodeError) else str(exc)
            raise PlemError(f"{path} is not a plem recording", what="JSON lines from "
                            "`plem record`", why=f"line {n}: {why}",
                            how="Record again with plem record", file=str(path), line=n) from None
        if kind == "header":
            header = item
        elif kind in rows:
            rows[kind].append(item)
    if header is None or not rows["joint_states"]:
        raise PlemError(f"{path} holds no joint states", what="A `plem record` file",
                        why="No header or no joint_states lines", how="Record again")
    return {"header": header, **rows}


def run_plot(args) -> int:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlemError("plem plot needs matplotlib", what="matplotlib installed",
                        why="It is an optional extra", how="pip install matplotlib (the plot extra: pip install '.[plot]' in a checkout)"
                        ) from None
    rec = load_recording(Path(args.file))
    panels = plot_recording(rec, Path(args.out), plt)
    print(f"wrote {args.out}: {', '.join(panels)}")
    return 0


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
    jitter = []
    rate = rec["rt"][-1]["msg"]["rate_hz"] if rec["rt"] else 1000.0
    for a, b in zip(js, js[1:]):
        dc = b["msg"].get("cycle", 0) - a["msg"].get("cycle", 0)
        if dc > 0:
            jitter.append((b["msg"]["stamp"] - a["msg"]["stamp"] - dc / rate) * 1e6)
    if jitter:
        ax.hist(jitter, bins=60)
    ax.set_title("RT period jitter (joint_states stamps vs their cycle count)")
    ax.set_xlabel("us")
    titles.append(ax.get_title())
    axes[n - 1].set_xlabel("s") if n else None
    fig.tight_layout()
    tmp = out.with_name(out.name + ".part.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, out)
    return titles


# --- restart -------------------------------------------------------------------------------
def add_restart_parser(sub) -> None:
    p = sub.add_parser("restart", help="restart one component of a robot (operator role)")
    p.add_argument("robot")
    p.add_argument("component", help="rt_driver, controller_manager, planner, bridge or "
                                     "ai_server")
    _common(p)
    p.set_defaults(run=run_restart)


def run_restart(args) -> int:
    from plem_runtime.bus.session import Bus

    session = _session(args)
    bus = Bus(session, args.robot)
    try:
        ack = bus.request(keys.SUPERVISOR_RESTART, m.RestartRequest(component=args.component),
                          timeout=40.0)
    finally:
        bus.close()
    if not ack.ok:
        raise UsageError(f"{args.robot}: {args.component} was not restarted",
                         what="A component of this launch", why=ack.reason,
                         how="See `plem list` for the components")
    print(f"{args.robot}: {ack.reason}")
    return 0
