"""``plem validate-description <package_name|path>``: check a description package.

    plem validate-description wim_description
    plem validate-description ./my_robot_description --json
    plem validate-description my_robot_description urdf_file:=/path/to/robot.urdf.xacro
    plem validate-description my_robot_description simulator:=mujoco

It runs every check of the spec's Validation Rules and Cross-File Consistency sections and
reports every finding (codes: ``--list-codes``). Exit code 0: clean (warnings allowed unless
``--strict``); 1: errors found; 2: bad usage.

With ``simulator:=mujoco`` it also builds the MuJoCo model plem-launch would run (in memory,
DAE meshes converted into a temporary folder): a model MuJoCo refuses, or no MuJoCo, is an
error (PLEM701), a part of the URDF the model leaves out a warning (PLEM702), and what was
converted is printed as information (``--json``: ``simulator``).

The text report prints the first :data:`MAX_SHOWN` findings and says how many more there
are, by code (a URDF of 10,000 joints printed 20,001 findings, 7.8 MB); ``--max-findings 0``
prints every one, and ``--json`` always holds them all. Lists in a finding's text and in the
summary line stop at ten names (plem_runtime.description.findings.listed).
"""

from __future__ import annotations


import msgspec

from plem_runtime.description.loader import Report, validate
from plem_runtime.errors import ExitCode
from plem_runtime.description.findings import CODES, first_of_each, listed

#: Findings the text report prints by default (--max-findings; 0 is all of them).
MAX_SHOWN = 50
from plem_runtime.launch.arguments import DECLARED, MOCK_SWITCHES, parse_bool
from plem_runtime.launch.rosargs import parse_ros_args

ROS_ARGS = {name: DECLARED[name].help for name in ("urdf_file", "srdf_file", "simulator")} | {
    name: "true|false: validate as plem-launch would run it in simulation (the plugin need "
          "not be installed)" for name in MOCK_SWITCHES}


def add_parser(sub) -> None:
    p = sub.add_parser(
        "validate-description", help="check a description package against the protocol",
        description="Check a description package: discovery, URDF and ros2_control, DOF, "
                    "joint limits, controllers, SRDF and kinematics. Accepts urdf_file:= "
                    "and srdf_file:= overrides.")
    p.add_argument("package", nargs="?", help="package name (found on the package path) or path")
    p.add_argument("--urdf-file", help="URDF override (same as urdf_file:=)")
    p.add_argument("--srdf-file", help="SRDF override (same as srdf_file:=)")
    p.add_argument("--json", action="store_true", help="print the findings as JSON")
    p.add_argument("--strict", action="store_true", help="treat warnings as errors")
    p.add_argument("--max-findings", type=int, default=MAX_SHOWN, metavar="N",
                   help=f"print at most N findings (default {MAX_SHOWN}; 0: all; --json "
                        "always has all)")
    p.add_argument("--list-codes", action="store_true", help="print every finding code")
    p.set_defaults(run=run, accepts_ros_args=True)


def render_human(report: Report, max_shown: int = MAX_SHOWN) -> str:
    out = []
    d = report.description
    findings = report.findings
    shown = first_of_each(findings, max_shown)
    for f in shown:
        out.append(f.render())
    kept = {id(f) for f in shown}
    hidden = [f for f in findings if id(f) not in kept]
    if hidden:
        by_code: dict[str, int] = {}
        for f in hidden:
            by_code[f.code] = by_code.get(f.code, 0) + 1
        counts = listed([f"{n} {code}" for code, n in
                         sorted(by_code.items(), key=lambda item: -item[1])])
        out.append(f"... and {len(hidden)} more finding{'s' * (len(hidden) != 1)} not shown "
                   f"({counts}): --max-findings 0 prints them all, --json lists them")
    n_err, n_warn = len(report.errors), len(report.warnings)
    summary = f"{report.package}: {n_err} error{'s' * (n_err != 1)}, " \
              f"{n_warn} warning{'s' * (n_warn != 1)}"
    if d is not None:
        summary += f" ({d.model.dof} DOF: {listed(d.model.actuated)}"
        summary += "; SRDF" if d.srdf is not None else "; no SRDF"
        summary += ")"
    out.append(summary)
    return "\n".join(out)


#: What to do about each kind of thing the MuJoCo model leaves out (PLEM702).
LOSS_HOW = {
    "mesh": "Put the mesh where its URI points through the package path (PLEM_PACKAGE_PATH), "
            "or give a format trimesh reads",
    "<inertial>": "Give the link an <inertial> (its mass, centre of mass and inertia)",
    "mimic": "Mimic a joint that moves, which MuJoCo's model has",
}


def simulate(report: Report) -> list[str]:
    """Build the MuJoCo model of the validated package, as ``plem-launch simulator:=mujoco``
    does at resolve time, and add what it found to ``report``; returns the information lines
    (meshes converted, mimic equalities). The model is thrown away: nothing is written
    but the converted meshes, into a temporary folder."""
    from plem_runtime.description.findings import finding
    from plem_runtime.description.package_path import PackagePath
    from plem_runtime.errors import PlemError
    from plem_runtime.launch.description_to_plan import joints_from
    from plem_runtime.sim import physics_model

    d = report.description
    if d is None or not report.ok:
        return []  # the launch would stop at the errors above: no model to build
    try:
        model = physics_model.build(d.urdf_xml, joints_from(d), PackagePath(), cache_dir=None)
    except PlemError as exc:
        report.findings.append(finding("PLEM701", exc.title, what=exc.what, why=exc.why,
                                       how=exc.how, file=exc.file))
        return []
    for note in (n for n in model.notes if physics_model.is_loss(n)):
        how = next((h for word, h in LOSS_HOW.items() if word in note), LOSS_HOW["mimic"])
        report.findings.append(finding(
            "PLEM702", "The MuJoCo model leaves out part of the URDF",
            what="simulator:=mujoco makes its model from the URDF, with every mesh, mass and "
                 "mimic joint it has", why=note, how=how + "; the launch runs as it is"))
    return [f"simulator:=mujoco: MuJoCo model of {len(model.joints)} joints, cameras "
            f"{', '.join(model.cameras)}"] + [
        f"simulator:=mujoco: {n}" for n in model.notes if not physics_model.is_loss(n)]


def render_json(report: Report, simulator: list[str] | None = None) -> str:
    d = report.description
    doc = {
        "package": report.package,
        "path": str(report.path) if report.path else None,  # found, even when it fails
        "ok": report.ok,
        "errors": len(report.errors),
        "warnings": len(report.warnings),
        "findings": report.findings,
        "model": None if d is None else {
            "robot": d.model.name, "dof": d.model.dof, "joints": list(d.model.actuated),
            "srdf": d.srdf is not None,
        },
    }
    if simulator is not None:
        doc["simulator"] = simulator
    return msgspec.json.format(msgspec.json.encode(doc).decode(), indent=2)


def run(args) -> int:
    from plem_runtime.errors import UsageError

    if args.max_findings < 0:
        raise UsageError(f"--max-findings {args.max_findings} is below 0",
                         what="--max-findings N: print at most N findings, 0 for all",
                         why=f"Got {args.max_findings}", how="For example --max-findings 0")
    if args.list_codes:
        for code, (severity, meaning) in CODES.items():
            print(f"{code}  {severity.value:<7}  {meaning}")
        return int(ExitCode.OK)
    overrides = parse_ros_args(args.extra, ROS_ARGS, prog="plem validate-description")
    if not args.package:
        raise UsageError(
            "plem validate-description: no package given",
            what="A package name or path: plem validate-description <package_name|path>",
            why="No package argument", how="For the default robot: "
                                           "plem validate-description wim_description")
    mock = any(parse_bool(name, overrides[name]) for name in MOCK_SWITCHES if name in overrides)
    report = validate(args.package,
                     urdf_file=args.urdf_file or overrides.get("urdf_file"),
                     srdf_file=args.srdf_file or overrides.get("srdf_file"),
                     mock_hardware=mock)
    simulator = overrides.get("simulator", "kinematic")
    if simulator not in DECLARED["simulator"].choices:
        raise UsageError(f"plem validate-description: simulator:={simulator} is not a simulator",
                         what="simulator:=kinematic|mujoco (mujoco also builds its model)",
                         why=f"Got {simulator!r}", how="For example simulator:=mujoco")
    mujoco = simulator == "mujoco"
    info = simulate(report) if mujoco else []
    print(render_json(report, info if mujoco else None) if args.json
          else render_human(report, args.max_findings))
    if mock and not args.json and report.description is not None:
        for block in report.description.model.ros2_control:
            print(f"use_mock_hardware:=true: ros2_control '{block.name}' ({block.plugin}) "
                  "runs on the RT driver's simulated arm")
    if not args.json:
        for line in info:
            print(line)
    failed = not report.ok or (args.strict and report.warnings)
    return int(ExitCode.FAILURE if failed else ExitCode.OK)
