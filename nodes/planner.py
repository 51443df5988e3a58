"""The planner process: MoveIt's place, started only when the package has an SRDF.

    python -m nodes.planner --plan /tmp/wim_launch_<ts>/plan.json
    python -m nodes.planner --package wim_description --connect tcp/127.0.0.1:7447

It reads the URDF, the SRDF and kinematics.yaml named in the plan, and serves plan, execute,
ik, fk and named_states over Zenoh (plem_runtime.bus.keys). Execution goes through the
controller manager with the client API; the current state comes from joint_states.

Each key has a lane of its own (plem_runtime.bus.session.Lane), so that nobody's slow work
holds up anybody else's: IK and plans (CPU work, capped in time by motion.planning) one
worker each and a short queue, refusing more as busy; execute its own two workers, so an
execute never waits behind an IK or a plan. On stop, IK and plans in flight are abandoned
(the planner's stop event), and an execute cancels the goal it started, as move_group's
trajectory execution manager stops its trajectory when it goes down.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

from plem_runtime.bus import keys
from plem_runtime.bus import messages as m
from plem_runtime import key_chunks
from plem_runtime.bus.session import Bus
from plem_runtime.client import RobotClient
from plem_runtime.errors import ComponentError, ZenohError
from plem_runtime.description.kinematics_config import load_kinematics
from plem_runtime.launch.node_runtime import NodeContext, run_node
from plem_runtime.launch.node_scope import NodeScope
from plem_runtime.description.package_path import PackagePath
from plem_runtime.motion.mesh_capsules import mesh_capsules
from plem_runtime.motion.planning import PlanError, Planner
from plem_runtime.description.srdf import SrdfError, parse_srdf
from plem_runtime.description.urdf_model import UrdfError, parse_urdf

NAME = "planner"
#: Imported inside functions at every start, which the fork server imports once for all
#: its children (fork_server.top_level_imports): the sampling
#: planner's and the IK restarts' random generators.
STARTUP_IMPORTS = ("numpy.random",)
#: IK and plan calls waiting for the one worker of their lane; more are refused as busy.
#: Four capped IK calls wait at most 4 s, inside the client's 10 s; four plans of a
#: median 10 ms wait a fraction of a second.
SLOW_BACKLOG = 4
#: executes run at once (a second one preempts the first at the controller, as a second
#: goal does), and wait beyond those
EXECUTE_WORKERS, EXECUTE_BACKLOG = 2, 2
#: s an execute waits, beyond the trajectory's duration, for the controller's result
RESULT_MARGIN = 30.0


def load_planner(plan, stop=None) -> Planner:
    """The planner of ``plan``'s robot; ``stop`` (a threading.Event) abandons its work."""
    if not plan.srdf_file:
        raise ComponentError("The planner needs an SRDF", what="An SRDF in the launch plan",
                             why="The plan names none", how="Add srdf/*.srdf to the package")
    try:
        urdf_xml = Path(plan.urdf_file).read_text()
        model, _ = parse_urdf(urdf_xml, file=plan.urdf_file)
        srdf, _ = parse_srdf(Path(plan.srdf_file).read_text(), file=plan.srdf_file)
    except (UrdfError, SrdfError) as exc:
        f = exc.findings[0]
        raise ComponentError(f.title, what=f.what, why=f.why, how=f.how, file=f.file) from None
    except OSError as exc:
        raise ComponentError("Cannot read the robot description", what="The plan's URDF and "
                             "SRDF", why=str(exc), how="Re-run plem-launch") from None
    kinematics = None
    if plan.kinematics_file:
        kinematics, _, findings = load_kinematics(Path(plan.kinematics_file))
        errors = [f for f in findings if f.severity.value == "error"]
        if errors:
            f = errors[0]
            raise ComponentError(f.title, what=f.what, why=f.why, how=f.how, file=f.file,
                                 line=f.line)
    # collision meshes -> capsules, from the cache when this model was seen before
    started = time.monotonic()
    launch_dir = Path(plan.launch_dir) if plan.launch_dir else None
    meshes, problems, source = mesh_capsules(model, urdf_xml, PackagePath(), launch_dir)
    if source != "none":
        logging.getLogger("plem.planner").info(
            "collision meshes: %d capsule(s) from %s in %.2f s", len(meshes), source,
            time.monotonic() - started)
    return Planner(model, srdf, plan.joints, kinematics, meshes, problems, stop)


class PlannerService:
    """The planner's queryables: plan, execute, IK, FK and named states, for the planner of
    one robot, with the arm's state and the controllers reached through ``client``."""

    def __init__(self, planner: Planner, client: RobotClient, bus: Bus, stop,
                 log: logging.Logger) -> None:
        self.planner, self.client, self.bus = planner, client, bus
        self.stop, self.log = stop, log

    def current(self) -> dict[str, float]:
        """The measured joint positions, or nothing when no joint state comes."""
        try:
            js = self.client.joint_state(timeout=2.0)
        except ZenohError:
            return {}
        return dict(zip(js.name, js.position))

    def fail(self, exc: PlanError) -> m.PlanReply:
        self.log.info("plan failed: %s: %s", exc.code, exc.reason)
        return m.PlanReply(ok=False, error_code=exc.code, reason=exc.reason)

    def plan(self, req: m.PlanRequest) -> m.PlanReply:
        try:
            reply = self.planner.plan(req, self.current())
        except PlanError as exc:
            return self.fail(exc)
        self.log.info("planned %d points, %.2f s, in %.1f ms", len(reply.points),
                      reply.duration, reply.planning_time * 1000)
        if reply.points:
            self.bus.publish(keys.PLANNER_GOAL, m.PlannedGoal(
                stamp=time.time(), group=req.group, joint_names=reply.joint_names,
                positions=list(reply.points[-1].positions), duration=reply.duration))
        return reply

    def settle(self, timeout: float = 3.0) -> None:
        """Wait (bounded) for the arm to come to rest: a plan starts where the arm is, and
        the controller refuses one that does not start there."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self.stop.is_set():
            try:
                js = self.client.joint_state(timeout=1.0, newer_than=time.time() - 0.05)
            except ZenohError:
                return
            if max(map(abs, js.velocity), default=0.0) < 1e-3:
                return
            time.sleep(0.01)

    def execute(self, req: m.PlanRequest) -> m.PlanReply:
        """Plan, send the plan to ``req.controller`` and wait for its result."""
        bad = key_chunks.problem(req.controller)
        if bad is not None:  # '*' would have sent the plan to every controller
            return m.PlanReply(ok=False, error_code="INVALID_CONTROLLER",
                               reason=f"controller {req.controller!r:.120} is not a "
                                      f"controller name: {bad}")
        if not req.start_state:
            self.settle()
        reply = self.plan(req)
        if not reply.ok:
            return reply
        goal = self.client.follow_joint_trajectory(reply.joint_names, reply.points,
                                                   req.controller)
        if not goal.accepted:
            return m.PlanReply(ok=False, error_code="CONTROLLER_REFUSED",
                               reason=f"controller '{req.controller}' refused the plan: "
                                      f"{goal.reason}", joint_names=reply.joint_names,
                               points=reply.points, duration=reply.duration)
        result = self.wait_result(goal, reply.duration + RESULT_MARGIN)
        if isinstance(result, str):
            return m.PlanReply(ok=False, error_code="PREEMPTED",
                               reason=f"the planner is stopping: goal {goal.goal_id} "
                                      f"{result}", joint_names=reply.joint_names,
                               points=reply.points, duration=reply.duration,
                               goal_id=goal.goal_id)
        ok = result.status is m.GoalStatus.SUCCEEDED
        self.log.info("executed goal %s: %s", goal.goal_id, result.status.value)
        return m.PlanReply(
            ok=ok, error_code="" if ok else "EXECUTION_FAILED",
            reason="" if ok else f"{result.status.value}: {result.error_string}",
            joint_names=reply.joint_names, points=reply.points, duration=reply.duration,
            planning_time=reply.planning_time, goal_id=goal.goal_id, result=result)

    def wait_result(self, goal, timeout: float) -> m.TrajectoryResult | str:
        """The goal's result. When the planner stops first, it cancels the goal (the
        controller brakes within the limits and holds) and says how that went."""
        deadline = time.monotonic() + timeout
        while not self.stop.is_set():
            if time.monotonic() >= deadline:
                raise TimeoutError(f"goal {goal.goal_id} gave no result within "
                                   f"{timeout:g} s")
            try:
                return goal.result(timeout=0.5)
            except TimeoutError:
                continue
        try:
            ack = goal.cancel(timeout=1.0)
        except ZenohError as exc:
            ack = m.Ack(ok=False, reason=exc.why)
        if not ack.ok:
            self.log.warning("could not cancel goal %s on stopping: %s", goal.goal_id,
                             ack.reason)
        return "cancelled" if ack.ok else f"not cancelled ({ack.reason})"

    def ik(self, req: m.IkRequest) -> m.IkReply:
        t0 = time.perf_counter()
        try:
            _, note = self.planner.ik_timeout(req.group, req.timeout)
            q = self.planner.ik(req.group, req.pose.position, req.pose.orientation,
                                req.seed or self.current(), timeout=req.timeout,
                                avoid_collisions=req.avoid_collisions)
        except PlanError as exc:
            return m.IkReply(ok=False, error_code=exc.code, reason=exc.reason,
                             solve_time=time.perf_counter() - t0)
        return m.IkReply(ok=True, reason=note, positions=q,
                         solve_time=time.perf_counter() - t0)

    def fk(self, req: m.FkRequest) -> m.FkReply:
        try:
            pos, quat = self.planner.fk(req.group, req.positions or self.current())
            g = self.planner.group(req.group)
        except PlanError as exc:
            return m.FkReply(ok=False, reason=exc.reason)
        return m.FkReply(ok=True, frame=g.chain.base, link=g.chain.tip, position=pos,
                         orientation=quat)

    def named_states(self, _req) -> m.NamedStatesReply:
        return m.NamedStatesReply(groups=self.planner.named_states())


def serve(scope: NodeScope, service: PlannerService) -> None:
    """Each key in a lane of its own (see the module's docstring)."""
    scope.serve(keys.PLAN, service.plan, backlog=SLOW_BACKLOG)
    scope.serve(keys.EXECUTE, service.execute, workers=EXECUTE_WORKERS,
                backlog=EXECUTE_BACKLOG)
    scope.serve(keys.IK, service.ik, backlog=SLOW_BACKLOG)
    scope.serve(keys.FK, service.fk)
    scope.serve(keys.NAMED_STATES, service.named_states)


def work(ctx: NodeContext) -> int:
    plan, log = ctx.plan, ctx.log
    planner = load_planner(plan, ctx.stop)
    for warning in planner.warnings:
        log.warning(warning)
    # on the way out: the token, then the lanes (IK and plans in flight end on ctx.stop,
    # executes cancel their goals), then the queryables and the client
    with Bus.for_plan(plan, NAME) as bus, NodeScope(bus, log) as scope:
        client = scope.enter_context(RobotClient(plan.robot_name, bus=bus))
        serve(scope, PlannerService(planner, client, bus, ctx.stop, log))
        scope.token(keys.ALIVE, component=NAME)
        log.info("planner ready: groups %s", ", ".join(
            f"{g.name} ({len(g.joints)} joints)" for g in planner.groups.values()))
        ctx.stop.wait()
    log.info("planner stopped")
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(NAME, argv, work)


if __name__ == "__main__":
    sys.exit(main())
