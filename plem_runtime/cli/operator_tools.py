"""Operator tools over Zenoh: ``plem list``, ``echo``, ``hz``, ``monitor``, ``restart``
(recordings: :mod:`plem_runtime.cli.record_play`). They connect as clients to a robot's
router (``--connect``, default tcp/127.0.0.1:7447) or with a Zenoh config (``--config``, e.g.
the security profile's monitor.json5), through :mod:`plem_runtime.cli.client_options`, and
read every key through :mod:`plem_runtime.bus.keys`."""

from __future__ import annotations

import json
import signal
import statistics
import sys
import threading
import time

import msgspec

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import check_robot
from plem_runtime.cli.client_options import add_client_options, client_session
from plem_runtime.errors import BusTimeout, UsageError
from plem_runtime.bus.security import profile_robot


def _stop_on_signals():
    stop = {"flag": False}

    def handler(signum, frame):
        stop["flag"] = True
    signal.signal(signal.SIGTERM, handler)
    return stop


def add_parser(sub) -> None:
    p = sub.add_parser("list", help="the robots on the network and their components, once")
    add_client_options(p)
    p.add_argument("--json", action="store_true")
    p.add_argument("--wait", type=float, default=1.5, help="s to listen (default 1.5)")
    p.set_defaults(run=run_list)

    p = sub.add_parser("echo", help="print the samples of a runtime key, decoded")
    p.add_argument("key", help="a key or key expression, e.g. plem/wim/joint_states")
    add_client_options(p)
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--count", type=int, default=0, help="stop after N samples")
    p.add_argument("--timeout", type=float, default=0.0,
                   help="give up after S s without a sample (0: wait forever)")
    p.set_defaults(run=run_echo)

    p = sub.add_parser("hz", help="the rate and jitter of a stream")
    p.add_argument("key")
    add_client_options(p)
    p.add_argument("--duration", type=float, default=0.0,
                   help="measure S s, print a summary and exit (0: every second, forever)")
    p.set_defaults(run=run_hz)

    p = sub.add_parser("monitor", help="a live view of a robot (or --once)")
    p.add_argument("robot", nargs="?", help="robot name (default: the first found)")
    add_client_options(p)
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--json", action="store_true", help="with --once: as JSON")
    p.add_argument("--rate", type=float, default=4.0, help="refreshes per second (4)")
    p.add_argument("--wait", type=float, default=2.5,
                   help="with --once: at most S s to collect (2.5; the 1 Hz streams)")
    p.set_defaults(run=run_monitor)

    add_restart_parser(sub)


# --- list ----------------------------------------------------------------------------------
def run_list(args) -> int:
    from plem_runtime.cli.monitor import Watch

    session = client_session(args)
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
    session = client_session(args)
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
                raise BusTimeout(f"No sample on {args.key}",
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
        raise BusTimeout(f"No reply from {args.key}", what="A component answering it",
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
    session = client_session(args)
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

    if args.robot is not None:
        check_robot(args.robot)  # '*' is not a robot: it watched them all as one
    session = client_session(args)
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


# --- restart -------------------------------------------------------------------------------
def add_restart_parser(sub) -> None:
    p = sub.add_parser("restart", help="restart one component of a robot (operator role)")
    p.add_argument("robot")
    p.add_argument("component", help="rt_driver, controller_manager, planner, bridge or "
                                     "ai_server")
    add_client_options(p)
    p.set_defaults(run=run_restart)


def run_restart(args) -> int:
    from plem_runtime.bus.session import Bus

    check_robot(args.robot)  # before a session is opened
    session = client_session(args)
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
