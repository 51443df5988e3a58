"""``config/kinematics.yaml``: the IK solver per planning group (MoveIt's format).

Each top-level key is a group name holding ``kinematics_solver``,
``kinematics_solver_search_resolution`` (rad), ``kinematics_solver_timeout`` (s) and
``kinematics_solver_attempts``. MoveIt 2's node-parameter wrapper
(``/**: ros__parameters: robot_description_kinematics: <group>: ...``) is read as well.
When the package has an SRDF but no kinematics.yaml, :func:`generate_kinematics_yaml` writes
the spec's KDL defaults.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import msgspec
import yaml

from plem_runtime.description.findings import Finding, finding
from plem_runtime.description.yamlio import LineMap, YamlLoadError, load_file

KDL_SOLVER = "kdl_kinematics_plugin/KDLKinematicsPlugin"


class GroupKinematics(msgspec.Struct, frozen=True, kw_only=True):
    kinematics_solver: str = KDL_SOLVER
    kinematics_solver_search_resolution: float = 0.005  # rad
    kinematics_solver_timeout: float = 0.05  # s per IK call
    kinematics_solver_attempts: int = 3  # checked, not used (MoveIt dropped it: motion.kinematics)


class KinematicsConfig(msgspec.Struct, frozen=True):
    groups: dict[str, GroupKinematics] = {}


def _unwrap(data: Any) -> tuple[Any, tuple]:
    if isinstance(data, dict) and len(data) == 1:
        (key, value), = data.items()
        if isinstance(value, dict) and isinstance(value.get("ros__parameters"), dict):
            params = value["ros__parameters"]
            inner = params.get("robot_description_kinematics", params)
            prefix = (key, "ros__parameters") + (
                ("robot_description_kinematics",) if "robot_description_kinematics" in params
                else ())
            return inner, prefix
    return data, ()


def parse_kinematics(data: Any, lines: LineMap, file: str
                     ) -> tuple[KinematicsConfig | None, list[Finding]]:
    findings: list[Finding] = []
    data, prefix = _unwrap(data)
    if not isinstance(data, dict) or not data:
        return None, [finding(
            "PLEM601", "kinematics.yaml is not a mapping of groups",
            what="<group>: {kinematics_solver: ..., kinematics_solver_timeout: ...}",
            why=f"The document is {'empty' if not data else type(data).__name__}",
            how="See the spec's kinematics.yaml example, or delete the file to have it "
                "generated", file=file)]
    groups: dict[str, GroupKinematics] = {}
    for group, params in data.items():
        path = prefix + (group,)
        if not isinstance(params, dict):
            findings.append(finding(
                "PLEM601", f"kinematics.yaml group '{group}' is not a mapping",
                what="<group>: {kinematics_solver: ..., ...}", why=f"{params!r}",
                how="Give the solver parameters as a mapping", file=file,
                line=lines.line(*path)))
            continue
        kwargs = {}
        for key, kind, check in (
                ("kinematics_solver", str, lambda v: bool(v)),
                ("kinematics_solver_search_resolution", float, lambda v: v > 0),
                ("kinematics_solver_timeout", float, lambda v: v > 0),
                ("kinematics_solver_attempts", int, lambda v: v >= 1)):
            if key not in params:
                continue
            value = params[key]
            good = isinstance(value, str) if kind is str else (
                isinstance(value, (int, float)) and not isinstance(value, bool)
                and math.isfinite(value) and (kind is float or float(value).is_integer()))
            if not good or not check(value):
                findings.append(finding(
                    "PLEM604", f"{key} of group '{group}' is invalid",
                    what={str: "a solver name such as " + KDL_SOLVER,
                          float: "a number above 0", int: "an integer of at least 1"}[kind],
                    why=f"{key}: {value!r}", how="Fix the value", file=file,
                    line=lines.line(*path, key)))
                continue
            kwargs[key] = kind(value)
        groups[str(group)] = GroupKinematics(**kwargs)
    return KinematicsConfig(groups), findings


def load_kinematics(path: Path, *, display: str | None = None
                    ) -> tuple[KinematicsConfig | None, LineMap, list[Finding]]:
    file = display or str(path)
    try:
        data, lines = load_file(path)
    except YamlLoadError as exc:
        return None, LineMap(), [finding(
            "PLEM601", "config/kinematics.yaml is not valid YAML",
            what="A YAML mapping of planning groups", why=str(exc),
            how="Fix the YAML, or delete the file to have it generated", file=file,
            line=exc.line)]
    config, findings = parse_kinematics(data, lines, file)
    return config, lines, findings


def generate_kinematics_yaml(groups: list[str]) -> str:
    """The kinematics.yaml generated at launch: KDL with the spec's conservative defaults."""
    defaults = GroupKinematics()
    doc = {g: msgspec.structs.asdict(defaults) for g in groups}
    header = ("# kinematics.yaml: generated by plem-launch (KDL solver, default parameters;\n"
              "# spec: config/kinematics.yaml). Copy it into config/ to keep and edit it.\n")
    return header + yaml.safe_dump(doc, sort_keys=False)
