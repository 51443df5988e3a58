"""A safety review of simulator:=mujoco (issue 30): what the physics backend, the simulator
reset and the model's meshes must not do. In process: the RT driver's cycle with the MuJoCo
arm (time driven by the test, one call a cycle), and the mesh preparation."""

from __future__ import annotations

import math
import os
import threading

import pytest

from conftest import robot_name
from plem_runtime.bus.messages import FaultCode, RobotMode
from plem_runtime.description.loader import load
from plem_runtime.description.package_path import PackagePath, builtin_root
from plem_runtime.launch.description_to_plan import joints_from
from plem_runtime.rt.backends import BackendError
from plem_runtime.rt.backends.sim import SimulatedArm
from plem_runtime.rt.driver import ModeRequest, RtDriver
from plem_runtime.rt.driver_config import RtDriverConfig
from plem_runtime.rt.shm import Segment

mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is not installed")

from plem_runtime.rt.backends.physics_arm import MAX_STEPS, MujocoArm  # noqa: E402
from plem_runtime.sim.mesh_convert import native_mesh  # noqa: E402
from plem_runtime.sim.physics_model import build  # noqa: E402

PERIOD_NS = 1_000_000


class ResetWatch(MujocoArm):
    """The MuJoCo arm, recording whether its brakes were on at each reset it applied."""

    def __init__(self, joints, params=None):
        super().__init__(joints, params)
        self.resets_braked: list[bool] = []

    def _apply_reset(self):
        self.resets_braked.append(self.hold)
        super()._apply_reset()


def _model(tmp_path, package="wim_description", scene=None):
    description, _ = load(package)
    joints = joints_from(description)
    model = build(description.urdf_xml, joints, PackagePath(), cache_dir=tmp_path / "meshes",
                  scene=scene)
    path = tmp_path / "sim_model.xml"
    path.write_text(model.xml)
    return joints, {"model": str(path), "period": 0.001}


def _arm(tmp_path, cls=MujocoArm, **kw):
    joints, params = _model(tmp_path, **kw)
    arm = cls(joints, params)
    arm.connect()
    return arm, joints


def _run(arm, t, n, command=None, hold=False):
    """``n`` cycles of 1 ms as the driver makes them; returns (states, t)."""
    states = []
    for _ in range(n):
        t += 0.001
        state = arm.read_state(t)
        states.append(state)
        arm.write_command(command if command is not None else state.position, hold)
    return states, t


class Rig:
    """The RT driver's cycle over ``backend``, on a real segment; the test is the clock."""

    def __init__(self, name, joints, backend):
        self.seg = Segment.create(name, len(joints), 1000.0)
        self.backend = backend
        self.driver = RtDriver(RtDriverConfig(), joints, self.seg, backend)
        self.t = 1_000_000_000

    def cycle(self, n=1):
        for _ in range(n):
            self.t += PERIOD_NS
            self.driver.cycle(self.t, self.t / 1e9)

    def close(self):
        self.seg.close()


# -- the simulator reset ------------------------------------------------------------------

def test_a_reset_is_applied_with_the_brakes_on_even_beside_a_mode_request(tmp_path,
                                                                          request):
    """A reset and a TRAJECTORY request (another client's) taken in the same cycle: the
    loop took both before the read that applies the reset, so the reset was applied with
    the brakes already off, under TRAJECTORY (hazard 72 says: only in BRAKED, brakes on)."""
    arm, joints = _arm(tmp_path, ResetWatch)
    rig = Rig(robot_name(request), joints, arm)
    try:
        rig.cycle(50)
        assert rig.driver._held and rig.driver.modes.mode is RobotMode.BRAKED
        reset = ModeRequest(RobotMode.BRAKED, False, simulator_reset=True)
        move = ModeRequest(RobotMode.TRAJECTORY, False)
        rig.driver.requests.put(reset)
        rig.driver.requests.put(move)
        rig.cycle(5)
        assert reset.done.is_set() and reset.accepted, reset.reason
        assert move.done.is_set() and move.accepted, move.reason  # (one cycle later)
        assert arm.resets_braked == [True]
    finally:
        rig.close()


def test_a_reset_clears_where_a_stuck_joint_stuck(tmp_path):
    """A stuck joint (a test's fault) stuck at A, the arm reset to its start: once the
    brakes come off, the joint was put back at A in one step (a 0.3 rad jump)."""
    arm, joints = _arm(tmp_path)
    arm.read_state(0.0)
    start = [j.initial for j in joints]
    away = [p + (0.3 if i == 0 else 0.0) for i, p in enumerate(start)]
    _, t = _run(arm, 0.0, 600, away)
    arm.inject("stuck_joint", 0)
    _, t = _run(arm, t, 20, away)
    _, t = _run(arm, t, 20, hold=True)
    arm.request_reset()
    states, t = _run(arm, t, 20, hold=True)
    assert abs(states[-1].position[0] - start[0]) < 1e-9
    states, t = _run(arm, t, 5, start)  # the brakes come off, the command at the start
    assert max(abs(s.position[0] - start[0]) for s in states) < 0.01, \
        [s.position[0] for s in states]


# -- what the backend reports -------------------------------------------------------------

class NanArm(SimulatedArm):
    """The kinematic arm whose encoder of joint 0 reads NaN once ``broken``."""

    broken = False

    def __init__(self, joints, params=None):
        super().__init__(joints, params)
        self.sent: list[tuple[list[float], bool]] = []

    def read_state(self, now):
        state = super().read_state(now)
        if self.broken:
            state.position[0] = math.nan
        return state

    def write_command(self, position, hold):
        self.sent.append((list(position), hold))
        super().write_command(position, hold)


def test_a_non_finite_reading_is_a_fault_and_never_commanded(request):
    """A backend that reads NaN (a vendor's decoding glitch; the simulators' encoder_jump
    with a NaN amount): no jump or following-error check sees a NaN (every comparison is
    false), TRAJECTORY was granted, and the stream, seeded from it, sent NaN to the arm with
    the brakes off."""
    joints = joints_from(load("indy7_v2_description")[0])
    arm = NanArm(joints)
    rig = Rig(robot_name(request), joints, arm)
    try:
        rig.cycle(50)
        arm.broken = True
        rig.cycle(5)
        assert rig.driver.modes.mode is RobotMode.FAULT
        assert rig.driver.modes.fault in (FaultCode.BACKEND_ERROR,
                                          FaultCode.COMMUNICATION_LOSS)
        assert all(math.isfinite(x) for x in rig.driver.measured)
        req = ModeRequest(RobotMode.TRAJECTORY, False)
        rig.driver.requests.put(req)
        rig.cycle(5)
        assert all(math.isfinite(x) for p, _ in arm.sent for x in p)
        assert not req.accepted
    finally:
        rig.close()


def test_the_physics_arm_refuses_a_non_finite_encoder_jump(tmp_path):
    arm, _ = _arm(tmp_path)
    with pytest.raises(ValueError):
        arm.inject("encoder_jump", 0, math.inf)
    with pytest.raises(ValueError):
        arm.inject("encoder_jump", 0, math.nan)


def test_an_unstable_step_is_an_error_not_a_jump_to_the_model_zero(tmp_path):
    """MuJoCo answers an unstable step (NaN or a huge value in the state) by resetting the
    whole simulation to the model's qpos0 (the URDF's zero, not the start pose; the scene's
    objects too) and the clock to 0, with a warning once. The driver saw the arm jump by
    1.57 rad (an ENCODER_JUMP at best), or, braked, nothing at all while the scene and the
    time went back."""
    arm, joints = _arm(tmp_path, scene=builtin_root() / "scenes" / "table_cube.xml")
    arm.read_state(0.0)
    states, t = _run(arm, 0.0, 50)
    where = list(states[-1].position)
    cube = arm.free_bodies["cube"]
    arm.data.qpos[cube] += 0.05  # the cube moved since the start
    errors, times, seen = 0, [], []
    arm.inject("push", 1, 1e30)  # (finite: accepted)
    for _ in range(3):
        t += 0.001
        try:
            seen.append(arm.read_state(t).position)
        except BackendError:
            errors += 1
        times.append(float(arm.data.time))
        arm.write_command(where, False)
    assert errors, "an unstable step was not reported"
    assert times == sorted(times), times  # the simulated clock never goes back
    assert all(max(abs(a - b) for a, b in zip(p, where)) < 0.01 for p in seen), seen
    assert max(abs(a - b) for a, b in zip(arm.positions(), where)) < 0.01
    assert abs(arm.data.qpos[cube] - arm._initial[cube] - 0.05) < 0.01  # not reset
    arm.inject("clear")
    states, t = _run(arm, t, 20, where)  # and it runs on
    assert max(abs(a - b) for a, b in zip(states[-1].position, where)) < 0.01


# -- the step cap ---------------------------------------------------------------------------

def test_a_step_slower_than_the_period_is_not_made_twenty_times_a_cycle(tmp_path):
    """A model whose step costs more than the period: every read made MAX_STEPS steps (20
    steps of 3 ms: a 60 ms cycle, the 1 kHz loop at 17 Hz, and the category-1 stop's
    wall-clock bound then ran out mid-stop). The time a read spends stepping is bounded by
    the period instead: the simulation falls behind, as the module says, not the loop."""
    arm, _ = _arm(tmp_path)
    arm.read_state(0.0)
    arm.step_cost = 3 * arm.period  # as connect measures it on a slow machine
    before = arm._steps
    arm.read_state(0.05)
    assert MAX_STEPS > 1
    assert arm._steps - before <= 1, arm._steps - before
    assert arm.behind_s > 0.04


# -- the model's meshes ---------------------------------------------------------------------

def test_a_native_mesh_that_is_no_regular_file_is_refused_before_mujoco_reads_it(tmp_path):
    """An STL or OBJ was handed to MuJoCo as it is: a FIFO hung plem-launch at resolve time
    (MuJoCo waits for a writer), a link to /dev/zero read until memory ran out, a 100 GB
    sparse file the same. The converted meshes had the collision meshes' rules; the native
    ones had none."""
    fifo = tmp_path / "link.stl"
    os.mkfifo(fifo)
    zero = tmp_path / "zero.obj"
    zero.symlink_to("/dev/zero")
    huge = tmp_path / "huge.stl"
    with open(huge, "wb") as f:
        f.truncate(100 * 1024 ** 3)
    for path in (fifo, zero, huge):
        with pytest.raises(OSError):
            native_mesh(path, tmp_path / "cache")


def test_a_urdf_naming_a_fifo_mesh_builds_without_it(tmp_path):
    description, _ = load("wim_description")
    joints = joints_from(description)
    fifo = tmp_path / "visual.stl"
    os.mkfifo(fifo)
    urdf = description.urdf_xml.replace(
        "</link>", f'<visual><geometry><mesh filename="file://{fifo}"/></geometry></visual>'
                   "</link>", 1)
    result = {}

    def run():
        result["model"] = build(urdf, joints, PackagePath(), cache_dir=tmp_path / "meshes")
    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(20)
    if worker.is_alive():  # (MuJoCo blocked on the FIFO: open it so that the thread ends)
        with open(fifo, "wb"):
            pass
        worker.join(60)
        pytest.fail("the model build hung on a FIFO named as a mesh")
    assert any("left out" in note for note in result["model"].notes), result["model"].notes


@pytest.mark.parametrize("mount", [{"pos": "abc"}, {"fovy": "wide"}, {"pos": [1, 2]},
                                   {"fovy": math.nan}, {"quat": [0, 0, 0, 0]}, {"link": 5}])
def test_a_launch_files_bad_camera_mount_is_a_usage_error(mount):
    """A mount's pose from a launch file: a string, two numbers, a NaN field of view or a
    link that is no name raised ValueError or TypeError out of the build (a traceback at
    resolve time), or built a camera that renders nothing."""
    from plem_runtime.errors import PlemError

    description, _ = load("wim_description")
    mount = {"link": "tcp", **mount}
    with pytest.raises(PlemError):
        build(description.urdf_xml, joints_from(description), PackagePath(), cache_dir=None,
              cameras={"wrist": mount})


# -- a real backend's methods of a simulator's names ----------------------------------------

class VendorArm:
    """A real robot's backend (a vendor's plugin) whose methods happen to bear the names of
    the simulator's calls: request_reset clears the drive's fault (and may move it home),
    restore loads its settings, snapshot takes a picture."""

    def __init__(self, joints, params=None):
        self.p = [j.initial for j in joints]
        self.calls: list[str] = []

    def connect(self):
        pass

    def disconnect(self):
        pass

    def read_state(self, now):
        from plem_runtime.rt.backends import BackendState
        return BackendState(list(self.p), [0.0] * len(self.p), [0.0] * len(self.p))

    def write_command(self, position, hold):
        pass

    def request_reset(self):
        self.calls.append("request_reset")

    def restore(self, positions):
        self.calls.append("restore")

    def positions(self):
        return list(self.p)

    def inject(self, kind, joint=0, amount=0.5):
        self.calls.append("inject")

    def snapshot(self):
        self.calls.append("snapshot")


class Scope:
    """What serve/serve_simulator declare (a NodeScope's calls, recorded)."""

    def __init__(self):
        self.served: list[str] = []
        self.timers: list[str] = []

    def serve(self, spec, handler, **options):
        self.served.append(spec.template)

    def timer(self, period, callback, *, name):
        self.timers.append(name)


def test_a_real_backends_method_named_like_a_simulators_is_never_served(request, tmp_path):
    """Served because a method of that name existed: a vendor's request_reset on
    plem/<robot>/rt_driver/sim/reset for any operator (the driver then skipped its jump
    check once, over an arm the vendor's reset may have moved), its inject on sim/
    inject_fault, its restore called at start with a stale segment's positions."""
    import json
    import logging
    import types

    import nodes.rt_driver as node

    joints = joints_from(load("indy7_v2_description")[0])
    arm = VendorArm(joints)
    rig = Rig(robot_name(request), joints, arm)
    log = logging.getLogger("test")
    try:
        rig.cycle(50)
        assert rig.driver._held
        req = ModeRequest(RobotMode.BRAKED, False, simulator_reset=True)
        rig.driver.requests.put(req)
        rig.cycle(2)
        assert req.done.is_set() and not req.accepted
        scope = Scope()
        plan = types.SimpleNamespace(robot_name=robot_name(request), joints=joints,
                                     dof=len(joints), launch_dir=str(tmp_path))
        (tmp_path / node.SIM_STATE).write_text(json.dumps(
            {"joints": [j.name for j in joints], "positions": [0.1] * len(joints)}))
        node.serve(scope, rig.driver, arm, plan, log)
        node.resume_simulation(arm, rig.seg, plan, log)
        node.keep_simulation(arm, plan, log)
        assert not [k for k in scope.served if "/sim/" in k], scope.served
        assert scope.timers == []
        assert arm.calls == [], arm.calls
    finally:
        rig.close()


def test_the_state_after_a_reset_shows_the_reset(tmp_path):
    """The snapshot SIM_STATE publishes was refreshed every 10th step only: for up to 10 ms
    after the reset was applied (after its reply), plem eval and the camera saw the last
    episode's end, the cube still in its success region."""
    arm, joints = _arm(tmp_path)
    arm.read_state(0.0)
    away = [j.initial + (0.3 if i == 0 else 0.0) for i, j in enumerate(joints)]
    _, t = _run(arm, 0.0, 500, away)
    _, t = _run(arm, t, 20, hold=True)
    while arm._steps % 10 != 1:
        _, t = _run(arm, t, 1, hold=True)
    arm.request_reset()
    _, t = _run(arm, t, 1, hold=True)
    shown = [arm.snapshot[2][a] for a in arm.qadr]
    assert max(abs(a - j.initial) for a, j in zip(shown, joints)) < 1e-9, shown
