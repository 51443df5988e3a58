"""What ``plem monitor`` and ``plem list`` see of the robots on a Zenoh network.

:class:`Watch` subscribes to the runtime's keys (all from :mod:`plem_runtime.bus.keys`) and keeps
the latest of each; :meth:`Watch.snapshot` turns them into one plain dict (the JSON of
``plem monitor --once --json``); :func:`render_text` and :func:`render_rich` draw it.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime.bus.session import decode_sample

STALE_S = 2.0  # a stream older than this shows as stale


class Watch:
    def __init__(self, session, robot: str | None = None) -> None:
        self.session = session
        self.robot = robot
        self.lock = threading.Lock()
        #: robot -> (component, instance) of every token: one component may run on several
        #: hosts (an AI server hosting a policy on a GPU box)
        self.alive: dict[str, set[tuple[str, str]]] = {}
        self.latest: dict[tuple[str, str], tuple[float, Any]] = {}  # (robot, what) -> msg
        self.feedback: dict[str, tuple[float, m.TrajectoryFeedback]] = {}
        self.logs: dict[str, deque] = {}
        self.limits: dict[str, m.JointLimitsReply] = {}
        self._limits_retry: dict[str, float] = {}
        self._subs = []
        # a named robot is watched on its own keys: a security profile made for one robot
        # allows only those (a subscription on plem/*/... would be denied as a whole)
        self._expr_robot = robot or "*"
        self._watch_tokens()
        streams = [("joint_states", keys.JOINT_STATES), ("robot_state", keys.ROBOT_STATE),
                   ("rt", keys.RT_DIAGNOSTICS), ("cm", keys.CM_DIAGNOSTICS),
                   ("ai", keys.AI_STATUS), ("supervisor", keys.SUPERVISOR_STATUS)]
        for what, spec in streams:
            self._sub(spec.format(robot=self._expr_robot), spec, what)
        self._sub(keys.FJT_FEEDBACK.format(robot=self._expr_robot, controller="*",
                                           goal_id="*"), keys.FJT_FEEDBACK, "feedback")
        self._sub(keys.LOG.format(robot=self._expr_robot, component="*"), keys.LOG, "log")

    def _robot_of(self, key_expr: str) -> str:
        return str(key_expr).split("/")[1]

    def _sub(self, expr: str, spec, what: str) -> None:
        def on_sample(sample) -> None:
            msg = decode_sample(sample, spec)
            if msg is None:
                return
            robot = self._robot_of(sample.key_expr)
            now = time.time()
            with self.lock:
                if what == "feedback":
                    self.feedback[robot] = (now, msg)
                elif what == "log":
                    self.logs.setdefault(robot, deque(maxlen=50)).append(msg)
                else:
                    self.latest[(robot, what)] = (now, msg)

        self._subs.append(self.session.declare_subscriber(expr, on_sample))

    def _watch_tokens(self) -> None:
        expr = keys.ALIVE.format(robot=self._expr_robot, component="*", instance="*")

        def on_token(sample) -> None:
            import zenoh

            f = keys.fields(keys.ALIVE, sample.key_expr)
            if f is None:
                return
            robot, comp, inst = f["robot"], f["component"], f["instance"]
            with self.lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    self.alive.setdefault(robot, set()).add((comp, inst))
                else:
                    self.alive.get(robot, set()).discard((comp, inst))

        liveliness = self.session.liveliness()
        self._subs.append(liveliness.declare_subscriber(expr, on_token, history=True))

    def _fetch_limits(self, robot: str) -> None:
        """The joint limits (for the bars), asked once, again every 5 s while missing."""
        if robot in self.limits or time.monotonic() < self._limits_retry.get(robot, 0.0):
            return
        self._limits_retry[robot] = time.monotonic() + 5.0
        try:
            for reply in self.session.get(keys.JOINT_LIMITS.format(robot=robot), timeout=0.5):
                if reply.ok is not None:
                    self.limits[robot] = m.decode(reply.ok.payload.to_bytes(),
                                                  m.JointLimitsReply)
                    return
        except Exception:
            return

    def robots(self) -> list[str]:
        with self.lock:
            names = {r for r, comps in self.alive.items() if comps}
            names |= {r for (r, _w) in self.latest}
        return sorted(names)

    def connected(self) -> bool:
        try:
            return bool(list(self.session.info.routers_zid()))
        except Exception:
            return False

    def snapshot(self) -> dict:
        robots = self.robots()
        robot = self.robot or (robots[0] if robots else None)
        out: dict[str, Any] = {"stamp": time.time(), "connected": self.connected(),
                               "robots": robots, "robot": robot}
        if robot is None:
            return out
        self._fetch_limits(robot)
        now = time.time()
        with self.lock:
            latest = {w: v for (r, w), v in self.latest.items() if r == robot}
            tokens = list(self.alive.get(robot, set()))
            fb = self.feedback.get(robot)
            logs = list(self.logs.get(robot, ()))
        alive = {c for c, _ in tokens}
        sup = latest.get("supervisor", (0, None))[1]
        comps = []
        names = [c.name for c in sup.components] if sup else sorted(alive)
        for name in names:
            c = next((c for c in sup.components if c.name == name), None) if sup else None
            comps.append({"name": name, "alive": name in alive,
                          "instances": sorted(i for n, i in tokens if n == name),
                          "state": c.state if c else ("running" if name in alive else "?"),
                          "enabled": c.enabled if c else True,
                          "pid": c.pid if c else None, "uptime": c.uptime if c else None,
                          "restarts": c.restarts if c else 0})
        out["components"] = comps
        out["supervisor"] = {"host": sup.host, "ready": sup.ready,
                             "age": now - latest["supervisor"][0]} if sup else None
        rs = latest.get("robot_state")
        out["robot_state"] = None if rs is None else {
            "mode": rs[1].mode.value, "fault": rs[1].fault.name, "fault_text": rs[1].fault_text,
            "accepting_commands": rs[1].accepting_commands, "age": now - rs[0]}
        js = latest.get("joint_states")
        lim = {j.name: j for j in self.limits[robot].joints} if robot in self.limits else {}
        if js is not None:
            msg = js[1]
            out["joint_states_age"] = now - js[0]
            out["joints"] = [{
                "name": n, "position": msg.position[i],
                "velocity": msg.velocity[i] if msg.velocity else 0.0,
                "effort": msg.effort[i] if msg.effort else 0.0,
                "min": lim[n].min_position if n in lim else None,
                "max": lim[n].max_position if n in lim else None,
                "max_velocity": lim[n].max_velocity if n in lim else None}
                for i, n in enumerate(msg.name)]
        else:
            out["joints"] = []
        rt = latest.get("rt")
        out["rt"] = None if rt is None else {
            "rate_hz": rt[1].rate_hz, "period_error_p50_us": rt[1].period_error_p50_us,
            "period_error_p99_us": rt[1].period_error_p99_us,
            "period_error_max_us": rt[1].period_error_max_us, "overruns": rt[1].overruns,
            "stalls": rt[1].stalls, "age": now - rt[0]}
        cm = latest.get("cm")
        goal = None
        if fb is not None and now - fb[0] < STALE_S:
            f = fb[1]
            goal = {"goal_id": f.goal_id, "time_from_start": f.time_from_start,
                    "duration": f.duration,
                    "progress": min(1.0, f.time_from_start / f.duration) if f.duration else
                    None,
                    "max_error": max((abs(e) for e in f.error), default=0.0)}
        out["controller"] = None if cm is None and goal is None else {
            "update_rate": cm[1].update_rate if cm else None,
            "idle": cm[1].idle if cm else False,
            "active_goal": (cm[1].active_goal or None) if cm else (goal or {}).get("goal_id"),
            "goal": goal, "age": now - cm[0] if cm else None}
        ai = latest.get("ai")
        out["ai"] = None if ai is None or ai[1].state in ("idle",) and not ai[1].chunks else {
            "state": ai[1].state, "policy": ai[1].policy, "chunks": ai[1].chunks,
            "rejected": dict(ai[1].rejected), "policy_errors": ai[1].policy_errors,
            "latency_ms_p99": ai[1].latency_ms_p99, "last_error": ai[1].last_error}
        out["logs"] = [{"stamp": r.stamp, "component": r.component, "level": r.level,
                        "message": r.message} for r in logs[-8:]]
        return out

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs = []


def _age(sec: float | None) -> str:
    if sec is None:
        return "-"
    return "stale" if sec > STALE_S else "live"


def _bar(pos: float, lo: float | None, hi: float | None, width: int = 24) -> str:
    if lo is None or hi is None or hi <= lo:
        return "(continuous)".ljust(width + 2)
    k = int(round((min(max(pos, lo), hi) - lo) / (hi - lo) * (width - 1)))
    return "[" + "".join("|" if i == k else "-" for i in range(width)) + "]"


def render_text(snap: dict) -> str:
    lines = [f"plem monitor  {time.strftime('%H:%M:%S', time.localtime(snap['stamp']))}  "
             f"{'connected' if snap['connected'] else 'DISCONNECTED (no router)'}",
             f"robots: {', '.join(snap['robots']) or 'none found'}"]
    robot = snap.get("robot")
    if robot is None:
        return "\n".join(lines)
    lines.append(f"robot: {robot}")
    rs = snap.get("robot_state")
    if rs:
        fault = "" if rs["fault"] == "NONE" else f"  FAULT {rs['fault']}: {rs['fault_text']}"
        lines.append(f"mode: {rs['mode']}  accepting commands: {rs['accepting_commands']}"
                     f"  ({_age(rs['age'])}){fault}")
    lines.append("components:")
    for c in snap.get("components", []):
        up = f"{c['uptime']:.0f}s" if c.get("uptime") is not None else "-"
        lines.append(f"  {c['name']:<19} {c['state']:<11} {'alive' if c['alive'] else 'no token':<9}"
                     f" pid {c['pid'] or '-':<7} up {up:<7} restarts {c['restarts']}")
    if snap.get("joints"):
        lines.append(f"joints ({_age(snap.get('joint_states_age'))}):")
        for j in snap["joints"]:
            lines.append(f"  {j['name']:<14} {_bar(j['position'], j['min'], j['max'])} "
                         f"{j['position']:+8.4f} rad  v {j['velocity']:+7.3f}  "
                         f"effort {j['effort']:+7.2f}")
    rt = snap.get("rt")
    if rt:
        lines.append(f"rt loop: {rt['rate_hz']:.0f} Hz  period error p50 "
                     f"{rt['period_error_p50_us']:.0f} us  p99 {rt['period_error_p99_us']:.0f} us"
                     f"  max {rt['period_error_max_us']:.0f} us  overruns {rt['overruns']}")
    ctl = snap.get("controller")
    if ctl:
        g = ctl.get("goal")
        if g:
            prog = f"{g['progress'] * 100:.0f}%" if g["progress"] is not None else "-"
            lines.append(f"controller: goal {g['goal_id']} {prog} ({g['time_from_start']:.2f} /"
                         f" {g['duration']:.2f} s), max error {g['max_error'] * 1e3:.2f} mrad")
        else:
            idle = " (idle: nothing to command)" if ctl.get("idle") else ""
            lines.append(f"controller: {ctl['update_rate'] or 0:.0f} Hz{idle}, no active goal")
    ai = snap.get("ai")
    if ai:
        rej = ", ".join(f"{k} {v}" for k, v in sorted(ai["rejected"].items())) or "none"
        lines.append(f"ai: {ai['state']} policy {ai['policy'] or '-'}  chunks {ai['chunks']}  "
                     f"rejected: {rej}")
    if snap.get("logs"):
        lines.append("log:")
        for r in snap["logs"]:
            stamp = time.strftime("%H:%M:%S", time.localtime(r["stamp"]))
            lines.append(f"  {stamp} [{r['component']}] {r['level']}: {r['message']}")
    return "\n".join(lines)


def render_rich(snap: dict):
    """The live view: the same content as render_text, in rich tables."""
    from rich.console import Group
    from rich.panel import Panel
    from rich.table import Table
    from rich.text import Text

    title = Text(f"plem monitor  {time.strftime('%H:%M:%S')}  ")
    title.append("connected" if snap["connected"] else "DISCONNECTED: no router",
                 style="green" if snap["connected"] else "bold red")
    parts: list = [title, Text(f"robots: {', '.join(snap['robots']) or 'none found'}")]
    robot = snap.get("robot")
    if robot is None:
        return Panel(Group(*parts), title="plem")
    rs = snap.get("robot_state")
    if rs:
        style = "red" if rs["fault"] != "NONE" or rs["mode"] in ("FAULT", "ESTOP") else "cyan"
        t = Text(f"mode {rs['mode']}", style=style)
        if rs["fault"] != "NONE":
            t.append(f"  FAULT {rs['fault']}: {rs['fault_text']}", style="bold red")
        if rs["age"] > STALE_S:
            t.append("  (stale)", style="yellow")
        parts.append(t)
    comps = Table("component", "state", "alive", "pid", "uptime", "restarts", expand=False)
    for c in snap.get("components", []):
        comps.add_row(c["name"], c["state"],
                      Text("yes", style="green") if c["alive"] else Text("no", style="red"),
                      str(c["pid"] or "-"),
                      f"{c['uptime']:.0f}s" if c.get("uptime") is not None else "-",
                      str(c["restarts"]))
    parts.append(comps)
    if snap.get("joints"):
        jt = Table("joint", "position", "", "velocity", "effort", expand=False)
        for j in snap["joints"]:
            jt.add_row(j["name"], _bar(j["position"], j["min"], j["max"]),
                       f"{j['position']:+.4f}", f"{j['velocity']:+.3f}", f"{j['effort']:+.2f}")
        parts.append(jt)
    rest = render_text({**snap, "components": [], "joints": [], "robot_state": None,
                        "logs": snap.get("logs", [])}).splitlines()[3:]
    parts.extend(Text(line) for line in rest if line != "components:")
    return Panel(Group(*parts), title=f"plem · {robot}")
