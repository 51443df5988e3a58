"""Resolve a bringup: arguments -> package -> checks -> generated files -> LaunchPlan.

The pipeline of ``plem-launch`` before any process starts (STYLE: a bringup is data before
it is processes):

1. **Resolve** the package through the package path (``robot_type:=X`` means
   ``X_description``) and apply the ``urdf_file:=``/``srdf_file:=`` overrides.
2. **Check** it as the spec's Validation Timing says for launch time and node startup (file
   existence, YAML and XML syntax, ros2_control tags, joint count and types): every error
   stops the launch with WHAT/WHY/HOW before any process starts; warnings are logged. A
   relaunch of an unchanged package takes the checked description from the cache
   (plem_runtime.description.description_cache: keyed by every file and argument that went
   into it), with the same warnings.
3. **Generate** into a new launch folder: the expanded URDF (and SRDF), ``controllers.yaml``
   when the package has none, ``kinematics.yaml`` when there is an SRDF and none, and the
   plan. The package is never written to.
4. **Decide** which components start, and why.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
import importlib.util
from dataclasses import dataclass, field

import msgspec

from plem_runtime import key_chunks
from plem_runtime.bus.session import DEFAULT_ROUTER
from plem_runtime.description.controllers_config import (
    generate_controllers_yaml, generated_state_interfaces)
from plem_runtime.description.description_cache import load_cached
from plem_runtime.description.loader import BUILTIN_HARDWARE
from plem_runtime.errors import PlemError, UsageError
from plem_runtime.description.findings import Finding
from plem_runtime.description.kinematics_config import generate_kinematics_yaml
from plem_runtime.launch.arguments import LaunchArgs, fed_parameters
from plem_runtime.launch.restart_policy import RestartPolicy, policy_from
from plem_runtime.plan import ComponentPlan, LaunchPlan, ZenohPlan
from plem_runtime.launch.description_to_plan import hardware_from, joints_from
from plem_runtime.launch import launch_folder
from plem_runtime.description.package_path import builtin_root

LOG = "[plem_launch]"


@dataclass
class Resolution:
    plan: LaunchPlan
    info: list[str] = field(default_factory=list)  # the spec's INFO lines, in order
    warnings: list[Finding] = field(default_factory=list)
    #: use_mock_hardware:=true: what runs in simulation instead (logged at WARNING).
    simulated: list[str] = field(default_factory=list)
    #: Which simulator runs the RT driver's arm, and what building its model noted.
    simulator: list[str] = field(default_factory=list)
    #: The description cache's own lines ("INFO: description cache: hit (...)"), logged
    #: first; a hit and a miss differ only in these.
    cache: list[str] = field(default_factory=list)


def node_available(node: str) -> bool:
    """Is the component's node module installed (``nodes.<name>``)?"""
    return importlib.util.find_spec(node) is not None


def _connect_from_listen(listen: list[str]) -> list[str]:
    """Where local components connect: the router's listen endpoints (0.0.0.0 -> loopback)."""
    out = []
    for ep in listen:
        proto, _, rest = ep.partition("/")
        host, _, port = rest.rpartition(":")
        if host in ("0.0.0.0", "[::]", "::"):
            host = "127.0.0.1"
        out.append(f"{proto}/{host}:{port}")
    return out


def _security(args: LaunchArgs) -> tuple[str, str, str, list[str]]:
    """The security profile's router and robot configs, and where the router listens."""
    from plem_runtime.bus.security import check_profile, router_listen

    if args.zenoh_config:
        raise UsageError("plem-launch: zenoh_config:= and zenoh_security:= both given",
                         what="One Zenoh configuration for the router",
                         why="The security profile brings its own router config",
                         how="Keep zenoh_security:= (edit its router.json5 for other settings)")
    folder = check_profile(args.zenoh_security)
    listen = list(args.zenoh_listen) or router_listen(folder)
    for ep in listen:
        if not ep.startswith("tls/"):
            raise UsageError(f"plem-launch: zenoh_listen:={ep} with the security profile",
                             what="A tls/<host>:<port> endpoint",
                             why="The secure profile listens on TLS only (with mTLS)",
                             how="For example zenoh_listen:=tls/127.0.0.1:7447")
    return (str(folder), str(folder / "router.json5"), str(folder / "robot.json5"), listen)


def resolve(args: LaunchArgs, *, create_folder: bool = True) -> Resolution:
    package = args.description_package
    if args.robot_type:
        if "description_package" in args.given:
            raise UsageError(
                "plem-launch: robot_type:= and description_package:= both given",
                what="One way of naming the robot",
                why=f"robot_type:={args.robot_type} and "
                    f"description_package:={args.description_package}",
                how="Keep description_package:= (robot_type:= is the legacy form)")
        package = f"{args.robot_type}_description"
    description, warnings, cache, save = load_cached(
        package, launch_folder.root(), urdf_file=args.urdf_file, srdf_file=args.srdf_file,
        mock_hardware=args.use_mock_hardware)
    res = Resolution(plan=None, warnings=list(warnings), cache=cache)  # type: ignore[arg-type]
    hardware = hardware_from(description)
    if args.use_mock_hardware:
        # every block runs on the RT driver's simulated arm; never silent (a real robot must
        # not be switched into simulation unnoticed): logged at WARNING, kept in the plan and
        # published in the supervisor's status
        for hw in hardware:
            res.simulated.append(
                f"ros2_control '{hw.name}': {hw.plugin} runs on the RT driver's simulated arm"
                if hw.plugin == BUILTIN_HARDWARE else
                f"ros2_control '{hw.name}': {hw.plugin or '(no plugin)'} replaced by "
                f"{BUILTIN_HARDWARE} on the RT driver's simulated arm")
        hardware = [msgspec.structs.replace(hw, plugin=BUILTIN_HARDWARE) for hw in hardware]
    robot = key_chunks.check(
        args.robot_name or description.robot_name, "robot name",
        how="Give robot_name:=<letters, digits and '_'>, or rename the package")
    folder = launch_folder.create() if create_folder else None
    try:
        _fill(res, args, description, hardware, robot, folder)
    except BaseException:  # a launch error found now, a full disk: no half-made folder
        launch_folder.discard(folder)
        raise
    if folder is not None:  # a launch that goes on: its description is cached for the next
        res.cache += save()
    return res


def _fill(res: Resolution, args: LaunchArgs, description, hardware, robot: str,
          folder) -> None:
    """Generate into ``folder`` (None: --print, nothing written) and decide the plan."""
    def put(name: str, text: str) -> str | None:
        if folder is None:
            return None
        return str(launch_folder.write(folder, name, text))

    urdf_path = put("robot.urdf", description.urdf_xml) or str(description.files.urdf)
    srdf_path = None
    if description.srdf is not None:
        srdf_path = put("robot.srdf", description.srdf_xml) or str(description.files.srdf)
    if description.files.controllers is not None:
        controllers = str(description.files.controllers)
    else:
        res.info.append("Auto-generating controllers.yaml (joint trajectory controller, from "
                        "joint_limits.yaml)")
        controllers = put("controllers.yaml",
                          generate_controllers_yaml(
                              list(description.model.actuated),
                              generated_state_interfaces(description.model)))
    kinematics = None
    if description.srdf is not None:
        if description.files.kinematics is not None:
            kinematics = str(description.files.kinematics)
        else:
            res.info.append("Auto-generating kinematics.yaml (KDL solver)")
            kinematics = put("kinematics.yaml",
                             generate_kinematics_yaml([g.name for g in description.srdf.groups]))
    elif any(c.auto_when == "srdf" and args.switch(c.name) != "false"
             for c in args.components):  # said only where a planner was asked for
        res.info.append("SRDF not found - MoveIt will not be started")

    components = _components(args, description, res, [hw.plugin for hw in hardware])
    simulator = _simulator(args, description, components, folder, res)
    _camera_needs_physics(components, simulator)
    listen = list(args.zenoh_listen)
    router_config, client_config, security_dir = args.zenoh_config, None, None
    if args.zenoh_security:
        security_dir, router_config, client_config, listen = _security(args)
    if not listen and not args.zenoh_connect:
        listen = [DEFAULT_ROUTER]
    connect = _connect_from_listen(listen) if listen else list(args.zenoh_connect)
    plan = LaunchPlan(
        robot_name=robot, package=description.package.name,
        package_path=str(description.package.path),
        launch_dir=str(folder) if folder else None, urdf_file=urdf_path, srdf_file=srdf_path,
        dof=description.model.dof, joints=joints_from(description),
        hardware=hardware, controllers_file=controllers,
        simulated=[*res.simulated, *res.simulator], simulator=simulator,
        kinematics_file=kinematics, components=components,
        zenoh=ZenohPlan(connect=connect, listen=listen,
                        user_config=router_config, remote=list(args.zenoh_connect),
                        client_config=client_config, security=security_dir),
        log_level=args.log_level, start=args.start, bringup=args.bringup)
    res.plan = plan
    write_plan(plan)


def shipped_scenes() -> list[str]:
    """The example scenes shipped in configs/scenes, by name."""
    return sorted(p.stem for p in builtin_root().joinpath("scenes").glob("*.xml"))


def scene_file(value: str) -> Path:
    """``scene:=``'s file: a path, or the name of a shipped scene (``table_cube``)."""
    if "/" not in value and not value.endswith(".xml") and value in shipped_scenes():
        return builtin_root() / "scenes" / f"{value}.xml"
    return Path(value).expanduser()


def _mounts(components: dict[str, ComponentPlan]) -> dict:
    """The cameras a launch file fixes to links: the camera component's ``mounts``
    (``{wrist: {link: tool0, pos: [0, 0, 0.05]}}``)."""
    cam = components.get("camera")
    mounts = cam.params.get("mounts") if cam is not None else None
    if mounts is not None and not (isinstance(mounts, dict) and
                                   all(isinstance(v, dict) for v in mounts.values())):
        raise UsageError("plem-launch: the camera's mounts are not a table of cameras",
                         what="mounts: {<camera>: {link: <link>, pos: [x, y, z]}}",
                         why=f"Got {mounts!r}", how="Fix the launch file's camera parameters")
    return dict(mounts or {})


def _camera_needs_physics(components: dict[str, ComponentPlan], simulator: str) -> None:
    """The camera renders the physics simulation's model: without it, a launch error now."""
    cam = components.get("camera")
    if cam is None or not cam.enabled or simulator == "mujoco":
        return
    runs = f"simulator:={simulator}" if simulator else "a real robot (no simulator)"
    raise UsageError("plem-launch: the camera needs simulator:=mujoco",
                     what="The camera component renders the MuJoCo model of the simulated "
                          "arm and its scene",
                     why=f"This launch runs {runs} ({cam.reason}): there is no model to "
                         "render",
                     how="Add simulator:=mujoco (with use_mock_hardware:=true for a real "
                         "robot's package), or drop cameras:= and camera:=true")


def _camera_names(components: dict[str, ComponentPlan], model_cameras: list[str]) -> None:
    """Every camera the camera component is to render is one of the model's."""
    from plem_runtime.sim.physics_model import SCENE_CAMERA

    cam = components.get("camera")
    if cam is None or not cam.enabled:
        return
    wanted = cam.params.get("cameras") or [SCENE_CAMERA]
    unknown = [c for c in wanted if c not in model_cameras]
    if unknown:
        raise UsageError(
            f"plem-launch: no camera '{unknown[0]}' in the simulation",
            what=f"cameras:= naming the model's cameras: {', '.join(model_cameras)}",
            why=f"The MuJoCo model (the URDF, the scene and the launch file's mounts) has "
                f"no camera {', '.join(repr(u) for u in unknown)}",
            how="Name one of those, add a <camera> to the scene file, or mount one on a "
                "link with the camera's mounts parameter in a launch file "
                "({wrist: {link: tool0, pos: [0, 0, 0.05]}})")


#: The launch folder's MuJoCo model (simulator:=mujoco): the RT driver steps it, the camera
#: renders it.
SIM_MODEL = "sim_model.xml"


def _simulator(args: LaunchArgs, description, components: dict[str, ComponentPlan],
               folder, res: Resolution) -> str:
    """Which simulator runs the RT driver's arm ("" when a real backend does). With
    simulator:=mujoco the model is built now (its errors stop the launch before anything
    starts) into the launch folder, and the RT driver's backend becomes ``mujoco``."""
    drv = components.get("rt_driver")
    if drv is None or not drv.enabled:
        if args.simulator == "mujoco" and "simulator" in args.given:
            raise UsageError("plem-launch: simulator:=mujoco without the RT driver",
                             what="The RT driver, whose simulated arm MuJoCo runs",
                             why="rt_driver is off in this launch",
                             how="Start rt_driver (rt_driver:=true), or drop simulator:=")
        return ""
    backend = drv.params.get("backend", "sim")
    if backend != "sim":
        if args.simulator == "mujoco":
            raise UsageError(
                f"plem-launch: simulator:=mujoco, but the RT driver drives '{backend}'",
                what="simulator:= chooses what runs the RT driver's simulated arm",
                why=f"The launch gives the RT driver the backend '{backend}' (a real robot)",
                how="Add use_mock_hardware:=true to simulate the package, or drop simulator:=")
        return ""
    if args.simulator == "kinematic":
        res.simulator.append("simulator: kinematic (the RT driver's arm is a kinematic servo: "
                             "no gravity, inertia or contact; simulator:=mujoco for physics)")
        return "kinematic"
    from plem_runtime.description.package_path import PackagePath
    from plem_runtime.sim.mesh_convert import CACHE_FOLDER
    from plem_runtime.sim.physics_model import build

    scene = None
    if args.scene:
        scene = scene_file(args.scene)
        if not scene.is_file():
            raise UsageError(f"plem-launch: scene:={args.scene} is not a file",
                             what="scene:=<an MJCF file> (a MuJoCo world: a table, objects)",
                             why=f"{scene} does not exist or is not a file",
                             how="Give the path of an .xml file, a scene shipped with "
                                 f"plem-runtime ({', '.join(shipped_scenes())}), or leave "
                                 "scene:= out")
    rate = float(drv.params.get("rate", 1000.0))
    model = build(description.urdf_xml, joints_from(description), PackagePath(),
                  cache_dir=(folder / CACHE_FOLDER) if folder is not None else None,
                  scene=scene, cameras=_mounts(components), period=1.0 / rate)
    _camera_names(components, model.cameras)
    path = str(launch_folder.write(folder, SIM_MODEL, model.xml)) if folder is not None \
        else GENERATED
    components["rt_driver"] = msgspec.structs.replace(drv, params={
        **drv.params, "backend": "mujoco",
        "backend_params": {**drv.params.get("backend_params", {}), "model": path}})
    res.simulator.append(
        f"simulator: mujoco (MuJoCo physics from the URDF, scene "
        f"{scene or 'floor and light'}; cameras {', '.join(model.cameras)})")
    res.info.extend(f"MuJoCo model: {note}" for note in model.notes)
    return "mujoco"


def write_plan(plan: LaunchPlan) -> None:
    """``<launch folder>/plan.json``, the file every component reads, and the private plans
    of the components with secrets (none without a folder: see launch_folder)."""
    launch_folder.write_plans(plan)


def _restart(comp, args: LaunchArgs) -> dict:
    """The component's whole restart policy, for the plan: RestartPolicy's defaults, its
    registry entry's keys, the launch file's ``restart=`` (a bad key or value stops the
    launch here, before any process starts)."""
    overrides = {**comp.restart, **args.restart.get(comp.name, {})}
    return dataclasses.asdict(policy_from(RestartPolicy(), overrides, comp.name))


def _auto_conditions(description, plugins: list[str]) -> dict[str, tuple[bool, str, PlemError]]:
    """Per auto condition: does it hold, the reason shown, and the error for "true" without
    it. ``plugins``: the hardware plugins the plan runs (after use_mock_hardware)."""
    has_srdf = description.srdf is not None
    plugins = sorted({p or "(none)" for p in plugins})
    rt_hardware = BUILTIN_HARDWARE in plugins
    package = description.package.name
    return {
        "srdf": (has_srdf, "an SRDF was found" if has_srdf else "no SRDF was found", PlemError(
            "{name}:=true but the package has no SRDF",
            what="An SRDF (srdf/*.srdf or srdf_file:=) for the {name}",
            why=f"Package '{package}' has no SRDF",
            how="Add an SRDF (plem create-description --with-moveit writes one), pass "
                "srdf_file:=/path, or use {name}:=auto|false")),
        "rt_hardware": (
            rt_hardware,
            f"the hardware plugin is {BUILTIN_HARDWARE}" if rt_hardware else
            f"the hardware plugin is {', '.join(plugins)}: the controller manager owns the "
            "joint state", PlemError(
                "{name}:=true but no <ros2_control> block uses the RT driver",
                what=f"A <ros2_control> block with the {BUILTIN_HARDWARE} plugin, which talks "
                     "to the RT driver through shared memory",
                why=f"Package '{package}' uses {', '.join(plugins)}: the RT driver would "
                    "simulate an arm that nothing commands, beside the hardware the controller "
                    "manager drives, and two components would publish joint_states",
                how="Drop {name}:=true (auto leaves it off), or switch the plugin to "
                    f"{BUILTIN_HARDWARE}")),
    }


def _components(args: LaunchArgs, description, res: Resolution,
                plugins: list[str]) -> dict[str, ComponentPlan]:
    conditions = _auto_conditions(description, plugins)
    out: dict[str, ComponentPlan] = {}
    for comp in args.components:
        name, value = comp.name, args.switch(comp.name)
        params = dict(args.parameters.get(name, {}))
        if comp.auto_when:
            holds, why, error = conditions[comp.auto_when]
            if value == "true" and not holds:
                raise PlemError(error.title.format(name=name), what=error.what.format(name=name),
                                why=error.why, how=error.how.format(name=name))
            enabled = holds if value == "auto" else value == "true"
            reason = f"{name}:=auto and {why}" if value == "auto" else f"{name}:={value}"
            if name not in args.given and value != "auto":
                reason += " (default)"
        elif comp.enabled_by and name not in args.switches and \
                getattr(args, comp.enabled_by, None):
            enabled, reason = True, f"{comp.enabled_by}:= given"
        else:
            enabled = value == "true"
            reason = f"{name}:={value}" + ("" if name in args.given else " (default)")
        params.update(fed_parameters(comp, args))
        if args.use_mock_hardware:
            params.update(comp.mock_params)
        if enabled and not node_available(comp.node):
            reason += "; not available in this version of plem-runtime"
        out[name] = ComponentPlan(name=name, enabled=enabled, reason=reason, node=comp.node,
                                  after=list(comp.after), params=params,
                                  restart=_restart(comp, args),
                                  realtime=comp.realtime,
                                  secret_params=list(comp.secret_params),
                                  secret_env=list(comp.secret_env))
    if any(c.auto_when == "srdf" and out[c.name].enabled for c in args.components) and \
            description.kinematics is not None:
        from plem_runtime.description.kinematics_config import KDL_SOLVER
        from plem_runtime.plugins import KINEMATICS_GROUP, installed

        named = {p.kinematics_solver for p in description.kinematics.groups.values()}
        # the entry points only for a solver of a plugin's (their scan took 40 ms of every
        # launch of a package that names KDL, as nearly all do)
        solvers = {KDL_SOLVER, *installed(KINEMATICS_GROUP)} if named - {KDL_SOLVER} else \
            {KDL_SOLVER}
        for group, params in description.kinematics.groups.items():
            if params.kinematics_solver not in solvers:
                raise PlemError(
                    f"Kinematics solver '{params.kinematics_solver}' (group '{group}') is not "
                    "installed",
                    what="A solver plugin that is installed and loadable (spec: Custom "
                         "Kinematics Solver)",
                    why=f"Installed solvers: {', '.join(sorted(solvers))}",
                    how=f"Install the package that provides it (entry-point group "
                        f"'{KINEMATICS_GROUP}'), use {KDL_SOLVER}, or planner:=false")
    cm, drv = out.get("controller_manager"), out.get("rt_driver")
    if cm is not None and cm.enabled and not (drv is not None and drv.enabled):
        if BUILTIN_HARDWARE in plugins:
            raise PlemError(
                "controller_manager:=true needs the RT driver on this host",
                what=f"The {BUILTIN_HARDWARE} plugin talks to the RT driver through shared "
                     "memory, so both run on the same host",
                why="rt_driver:=false and the URDF's hardware plugin is "
                    f"{BUILTIN_HARDWARE}",
                how="Start rt_driver here too, or use controller_manager:=false on this host, "
                    "or switch the plugin to mock_components/GenericSystem (or your own) to run "
                    "without the RT driver")
    return out


#: A generated file's place in --print, which writes none.
GENERATED = "(generated into the launch folder at launch)"


def describe(res: Resolution, router: bool) -> str:
    """The plan as text, for ``plem-launch --print`` and the start-up log: secret
    parameters redacted (plem_runtime.secrets)."""
    p = res.plan
    lines = [f"bringup:      {p.bringup}",
             f"robot:        {p.robot_name} ({p.dof} DOF: {', '.join(j.name for j in p.joints)})",
             f"package:      {p.package} ({p.package_path})",
             f"urdf:         {p.urdf_file}",
             f"srdf:         {p.srdf_file or '(none)'}",
             f"controllers:  {p.controllers_file or GENERATED}",
             f"kinematics:   {p.kinematics_file or (GENERATED if p.srdf_file else '(none)')}",
             "hardware:     " + (", ".join(f"{hw.name} ({hw.plugin})" for hw in p.hardware)
                                 or "(none)"),
             *(f"simulation:   use_mock_hardware:=true: {s}" for s in res.simulated),
             *(f"simulation:   {s}" for s in res.simulator),
             f"launch dir:   {p.launch_dir or '(none: --print writes nothing)'}",
             f"zenoh:        {'router listening on ' + ', '.join(p.zenoh.listen) if router else 'no local router'}"
             f"; components connect to {', '.join(p.zenoh.connect)}"
             + (f"; security profile {p.zenoh.security} (TLS, mTLS, ACL)"
                if p.zenoh.security else ""),
             "limits:       (effective: the stricter of the URDF and joint_limits.yaml)"]
    for j in p.joints:
        src = j.sources
        rng = "continuous" if j.min_position is None else \
            f"[{j.min_position:.4f}, {j.max_position:.4f}] ({src.get('position', '?')})"
        lines.append(f"  {j.name:<19} position {rng}, velocity {j.max_velocity:g} "
                     f"({src.get('velocity', '?')}), acceleration {j.max_acceleration:g} "
                     f"({src.get('acceleration', '?')}), jerk {j.max_jerk:g} "
                     f"({src.get('jerk', '?')})")
    lines.append("components:")
    for c in p.components.values():
        state = "start" if c.enabled and node_available(c.node) else \
            "not available" if c.enabled else "off"
        params = f" {c.shown_params()}" if c.params else ""
        lines.append(f"  {c.name:<19} {state:<14} ({c.reason}){params}")
    return "\n".join(lines)
