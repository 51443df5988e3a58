"""``config/joint_limits.yaml``: read it, check it, and merge it with the URDF ``<limit>``s.

Two forms are accepted, both under a top-level ``joint_limits:`` mapping:

- the spec's form: ``min_position``, ``max_position``, ``max_velocity``,
  ``max_acceleration``, ``max_jerk`` (``has_position_limits`` optional);
- the ROS2 form with ``has_<kind>_limits`` flags (``!degrees`` values included).

The effective limits start from ros2_control's rule: the URDF ``<limit>`` (position range
for revolute and prismatic joints, velocity, effort), then each YAML value whose flag is not
``false``. Where both give a limit, the stricter one applies, unlike ROS2 (where the YAML
wins): a YAML value looser than the URDF's is a finding (PLEM306 for the range, PLEM312 for
velocity and effort), so that a typo in a config file can never loosen what the robot's own
description promises. ``JointLimits.sources`` says which file each limit came from, and
``plem-launch --print`` shows it. A value whose flag is ``false`` is ignored, as ROS2 ignores it, and
PLEM307 warns, because in the spec's flagless form a user expects it to apply. One exception,
for safety: ``has_position_limits: false`` on a revolute or prismatic joint does not remove
the URDF's position range; only a continuous joint has no position limits.

Acceleration and jerk limits are needed by the RT driver's safety layer. When a joint has
none, the runtime derives conservative ones (full speed reached in
:data:`DERIVED_ACCEL_TIME` s, full acceleration in :data:`DERIVED_JERK_TIME` s) and PLEM309
warns. Velocity has no such default: a joint without any velocity limit is an error (PLEM308).
"""

from __future__ import annotations

import difflib
import math
from pathlib import Path
from typing import Any

import msgspec

from plem_runtime.description.findings import Finding, finding, listed
from plem_runtime.description.urdf_model import RobotModel
from plem_runtime.description.yamlio import LineMap, YamlLoadError, load_file

DERIVED_ACCEL_TIME = 0.5  # s from standstill to max_velocity
DERIVED_JERK_TIME = 0.1  # s from zero to max_acceleration
#: A YAML limit this much (relative) above the URDF's is the same value rounded (2.618 for
#: 2.61799): the stricter still applies, without a finding.
LOOSER_TOLERANCE = 1e-3

KINDS = ("position", "velocity", "acceleration", "deceleration", "jerk", "effort")
VALUE_KEYS = {
    "min_position": "position", "max_position": "position", "max_velocity": "velocity",
    "max_acceleration": "acceleration", "max_deceleration": "deceleration",
    "max_jerk": "jerk", "max_effort": "effort",
}
FLAG_KEYS = {f"has_{k}_limits": k for k in KINDS}
#: Keys ROS2 allows that this runtime reads but does not use.
OTHER_KEYS = {"has_soft_limits", "k_position", "k_velocity", "soft_lower_limit",
              "soft_upper_limit", "angle_wraparound"}
KNOWN_KEYS = set(VALUE_KEYS) | set(FLAG_KEYS) | OTHER_KEYS
TOP_LEVEL_OTHER = {"default_velocity_scaling_factor", "default_acceleration_scaling_factor"}


class JointLimits(msgspec.Struct, frozen=True, kw_only=True):
    """The effective limits of one joint, in rad (or m for prismatic joints) and seconds.

    ``min_position``/``max_position`` are None only for a continuous joint. ``derived``
    names the limits the runtime filled in (PLEM309) rather than the package giving them.
    """

    name: str
    min_position: float | None
    max_position: float | None
    max_velocity: float
    max_acceleration: float
    max_jerk: float
    max_effort: float | None = None
    derived: tuple[str, ...] = ()
    #: kind (position, velocity, acceleration, jerk, effort) -> where the effective value came
    #: from: "urdf", "joint_limits.yaml", "urdf+joint_limits.yaml" (each bound from another)
    #: or "derived"
    sources: dict[str, str] = {}

    @property
    def has_position_limits(self) -> bool:
        return self.min_position is not None and self.max_position is not None


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and \
        math.isfinite(value)


def load_joint_limits(path: Path, model: RobotModel, *, display: str | None = None
                      ) -> tuple[dict[str, JointLimits], list[Finding]]:
    """Read ``path`` against ``model``. Returns the effective limits of every actuated joint
    that could be computed, and all findings."""
    file = display or str(path)
    findings: list[Finding] = []

    def add(code: str, title: str, what: str, why: str, how: str, *key_path) -> None:
        findings.append(finding(code, title, what=what, why=why, how=how, file=file,
                                line=lines.line(*key_path) if key_path else None))

    lines = LineMap()
    try:
        data, lines = load_file(path)
    except YamlLoadError as exc:
        findings.append(finding(
            "PLEM301", "config/joint_limits.yaml is not valid YAML",
            what="A YAML mapping with a top-level joint_limits: key", why=str(exc),
            how="Fix the YAML (indentation, a missing colon, tabs); `plem create-description` "
                "writes a valid example", file=file, line=exc.line))
        return {}, findings
    entries = _entries(data, add)
    if entries is None:
        return {}, findings

    actuated = set(model.actuated)
    for name in entries:
        if name not in actuated:
            joint = model.joints.get(name)
            if joint is None:
                # suggest only a joint that has no entry of its own yet: the likely typo
                free = [j for j in model.actuated if j not in entries]
                close = difflib.get_close_matches(str(name), free, n=1)
                why = f"'{name}' is not a joint of the URDF"
                how = (f"Did you mean '{close[0]}'? " if close else "") + \
                    "Remove the entry or rename it to the URDF joint name"
            else:
                kind = "a mimic joint" if joint.mimic else f"a {joint.type} joint"
                why = f"'{name}' is {kind}, which is not actuated"
                how = "Remove the entry; only actuated joints take limits here"
            add("PLEM303", f"joint_limits.yaml has an entry for '{name}', which is not an "
                           "actuated joint",
                "One entry per actuated URDF joint, and no others", why, how,
                "joint_limits", name)

    result: dict[str, JointLimits] = {}
    for name in model.actuated:
        if name not in entries:
            add("PLEM302", f"joint_limits.yaml has no entry for joint '{name}'",
                "An entry under joint_limits: for every actuated URDF joint",
                f"Entries found: {listed(map(str, entries)) or 'none'}",
                f"Add joint_limits:\n        {name}:\n          min_position: ...\n"
                "          max_position: ...\n          max_velocity: ...\n"
                "          max_acceleration: ...\n          max_jerk: ...", "joint_limits")
            continue
        limits = _joint(name, entries[name], model, add)
        if limits is not None:
            result[name] = limits
    return result, findings


def _entries(data: Any, add) -> dict | None:
    if data is None:
        add("PLEM301", "config/joint_limits.yaml is empty",
            "A YAML mapping with a top-level joint_limits: key", "The file has no content",
            "Add a joint_limits: entry per actuated joint")
        return None
    if not isinstance(data, dict):
        add("PLEM301", "config/joint_limits.yaml is not a mapping",
            "A YAML mapping with a top-level joint_limits: key",
            f"The document is a {type(data).__name__}", "Start the file with `joint_limits:`")
        return None
    if "joint_limits" not in data:
        vendor = [k for k, v in data.items() if isinstance(v, dict) and "limit" in v]
        if vendor:
            how = ("This looks like a vendor format (<joint>: limit: {lower, upper, "
                   "velocity}). Rewrite it as joint_limits:\n        <joint>:\n"
                   "          min_position: <lower>\n          max_position: <upper>\n"
                   "          max_velocity: <velocity>\n          max_acceleration: ...\n"
                   "          max_jerk: ...")
        else:
            how = "Put the per-joint entries under a top-level `joint_limits:` key"
        add("PLEM301", "config/joint_limits.yaml has no joint_limits: key",
            "A YAML mapping with a top-level joint_limits: key (spec, joint_limits.yaml)",
            f"Top-level keys: {listed(map(str, data)) or 'none'}", how)
        return None
    entries = data["joint_limits"]
    if not isinstance(entries, dict):
        add("PLEM301", "joint_limits: is not a mapping of joints",
            "joint_limits: <joint name>: {limits}",
            f"joint_limits holds a {type(entries).__name__}",
            "Indent one entry per joint under joint_limits:", "joint_limits")
        return None
    return entries


def _joint(name: str, entry: Any, model: RobotModel, add) -> JointLimits | None:
    """The effective limits of joint ``name`` from its entry and the URDF, in the order a
    user fixes them: the entry's keys, the position range, velocity, acceleration and jerk,
    effort. None when a step finds an error that leaves no usable limits."""
    urdf = model.joints[name]
    path = ("joint_limits", name)
    values = _entry_values(name, entry, add, path)
    if values is None:
        return None
    sources: dict[str, str] = {}
    position = _position_range(name, urdf, values, sources, add, path)
    if position is None:
        return None
    lo, hi = position
    velocity = _stricter(name, "velocity", values.get("max_velocity"), urdf.velocity,
                         sources, add, path)
    if velocity is None or velocity <= 0:
        add("PLEM308", f"Joint '{name}' has no velocity limit",
            "max_velocity in joint_limits.yaml (or velocity= in the URDF <limit>)",
            "Neither gives a positive velocity limit",
            "Add max_velocity (rad/s, or m/s for a prismatic joint)", *path)
        return None
    accel, jerk, derived = _accel_and_jerk(name, velocity, values, sources, add, path)
    effort = _stricter(name, "effort", values.get("max_effort"), urdf.effort, sources, add,
                       path)
    return JointLimits(
        name=name, min_position=lo, max_position=hi, max_velocity=velocity,
        max_acceleration=accel, max_jerk=jerk,
        max_effort=effort if effort and effort > 0 else None, derived=tuple(derived),
        sources=sources,
    )


def _entry_values(name: str, entry: Any, add, path: tuple) -> dict[str, float] | None:
    """The numeric limits a joint's entry applies, by key (PLEM301 not a mapping, PLEM310 an
    unknown key, PLEM304 a bad flag or value, PLEM307 a value its flag turns off). None
    when the entry has an error."""
    if not isinstance(entry, dict):
        add("PLEM301", f"joint_limits entry for '{name}' is not a mapping",
            "<joint>: {min_position: ..., max_velocity: ...}",
            f"The entry is {entry!r}", "Give the limits as a mapping", *path)
        return None
    ok = True
    for key in entry:
        if key not in KNOWN_KEYS:
            close = difflib.get_close_matches(str(key), sorted(KNOWN_KEYS), n=1)
            add("PLEM310", f"Unknown key '{key}' in the limits of joint '{name}'",
                "Keys of the spec or of ROS2's joint_limits",
                f"'{key}' is not one of them, so it is ignored",
                f"Did you mean '{close[0]}'?" if close else "Remove the key", *path, key)
    flags: dict[str, bool] = {}
    for key, kind in FLAG_KEYS.items():
        if key in entry:
            if not isinstance(entry[key], bool):
                add("PLEM304", f"{key} of joint '{name}' is not true or false",
                    f"{key}: true|false", f"{key}: {entry[key]!r}",
                    "Use true or false", *path, key)
                ok = False
            else:
                flags[kind] = entry[key]
    values: dict[str, float] = {}
    for key, kind in VALUE_KEYS.items():
        if key not in entry:
            continue
        value = entry[key]
        if not _is_number(value):
            add("PLEM304", f"{key} of joint '{name}' is not a number",
                "Limits are finite numbers (rad, rad/s, ... ; !degrees allowed)",
                f"{key}: {value!r}", f"Give {key} as a number", *path, key)
            ok = False
            continue
        if flags.get(kind) is False:
            add("PLEM307", f"{key} of joint '{name}' is ignored: has_{kind}_limits is false",
                f"A limit applies only when its has_{kind}_limits flag is not false "
                "(ROS2's rule)",
                f"has_{kind}_limits: false and {key}: {value}",
                f"Set has_{kind}_limits: true to apply it, or remove {key}", *path, key)
            continue
        if key not in ("min_position", "max_position") and value <= 0:
            add("PLEM304", f"{key} of joint '{name}' is not positive",
                "All limits are positive (except position min/max)", f"{key}: {value}",
                f"Set {key} to a positive value", *path, key)
            ok = False
            continue
        values[key] = float(value)
    return values if ok else None


def _position_range(name: str, urdf, values: dict[str, float], sources: dict[str, str],
                    add, path: tuple) -> tuple[float | None, float | None] | None:
    """The effective (min, max) position, (None, None) for a continuous joint: the
    stricter of each bound of the YAML and the URDF (PLEM311 a range for a continuous
    joint, PLEM306 a YAML range wider than the URDF's). None when a revolute or prismatic
    joint has no range (PLEM313) or an empty one (PLEM305)."""
    lo, hi = urdf.lower, urdf.upper
    if urdf.type == "continuous":
        lo = hi = None
    else:
        sources["position"] = "urdf"
    if "min_position" in values or "max_position" in values:
        if urdf.type == "continuous":
            # as ros2_controllers treats it: a continuous joint has no position range, and
            # the RT driver never clamps it into one
            add("PLEM311", f"Joint '{name}' is continuous: its position range is ignored",
                "A continuous joint turns freely; the joint trajectory controller wraps it "
                "the short way and the RT driver never clamps its position",
                f"joint_limits.yaml gives min_position/max_position for '{name}', a "
                "continuous joint in the URDF",
                "Remove min_position/max_position, or make the joint revolute in the URDF "
                "if it really has a range", *path)
            lo = hi = None
            sources.pop("position", None)
        else:
            lo, hi = _stricter_range(name, urdf, values, sources, add, path)
    if urdf.type != "continuous" and (lo is None or hi is None):
        add("PLEM313", f"Joint '{name}' has no position range",
            "A revolute or prismatic joint has min_position and max_position "
            "(here or in the URDF <limit lower upper>)",
            "Neither joint_limits.yaml nor the URDF gives both",
            "Add min_position and max_position", *path)
        return None
    if lo is not None and hi is not None and not lo < hi:
        add("PLEM305", f"min_position is not below max_position for joint '{name}'",
            "min_position < max_position", f"min_position: {lo}, max_position: {hi}",
            "Swap or fix the two values", *path, "min_position")
        return None
    return lo, hi


def _stricter_range(name: str, urdf, values: dict[str, float], sources: dict[str, str],
                    add, path: tuple) -> tuple[float | None, float | None]:
    """Each bound of a revolute or prismatic joint: the stricter of the YAML's and the
    URDF's (PLEM306 when the YAML's range is wider)."""
    ylo = values.get("min_position", urdf.lower)
    yhi = values.get("max_position", urdf.upper)
    if urdf.lower is not None and urdf.upper is not None and ylo is not None and \
            yhi is not None and (ylo < urdf.lower - 1e-9 or yhi > urdf.upper + 1e-9):
        add("PLEM306", f"Position range of '{name}' is wider than the URDF <limit>",
            "joint_limits.yaml narrows the URDF range, it should not widen it",
            f"joint_limits [{ylo:.4f}, {yhi:.4f}] vs URDF "
            f"[{urdf.lower:.4f}, {urdf.upper:.4f}]",
            f"Check which is right; the runtime uses the stricter of each bound: "
            f"[{max(ylo, urdf.lower):.4f}, {min(yhi, urdf.upper):.4f}]", *path)
    lo_from = "joint_limits.yaml" if "min_position" in values else "urdf"
    hi_from = "joint_limits.yaml" if "max_position" in values else "urdf"
    if ylo is not None and urdf.lower is not None and urdf.lower > ylo:
        ylo, lo_from = urdf.lower, "urdf"
    if yhi is not None and urdf.upper is not None and urdf.upper < yhi:
        yhi, hi_from = urdf.upper, "urdf"
    sources["position"] = lo_from if lo_from == hi_from else "urdf+joint_limits.yaml"
    return ylo, yhi


def _accel_and_jerk(name: str, velocity: float, values: dict[str, float],
                    sources: dict[str, str], add, path: tuple
                    ) -> tuple[float, float, list[str]]:
    """The acceleration and jerk limits, each given or derived (PLEM309 names what was
    derived and from what), and the names of the derived ones."""
    derived = []
    how_derived = []  # what the runtime derived, and from what: only what it did
    accel = values.get("max_acceleration")
    jerk = values.get("max_jerk")
    sources["acceleration"] = "derived" if accel is None else "joint_limits.yaml"
    sources["jerk"] = "derived" if jerk is None else "joint_limits.yaml"
    if accel is None:
        accel = velocity / DERIVED_ACCEL_TIME
        derived.append("max_acceleration")
        how_derived.append(f"max_acceleration = max_velocity / {DERIVED_ACCEL_TIME} s "
                           f"= {accel:.3g}")
    if jerk is None:
        jerk = accel / DERIVED_JERK_TIME
        derived.append("max_jerk")
        source = "the derived" if "max_acceleration" in derived else "the given"
        how_derived.append(f"max_jerk = {source} max_acceleration / {DERIVED_JERK_TIME} s "
                           f"= {jerk:.3g}")
    if derived:
        add("PLEM309", f"Joint '{name}' has no {' or '.join(derived)}",
            "Acceleration and jerk limits for the RT driver's safety layer",
            f"Not given; the runtime derives {' and '.join(how_derived)}",
            "Set them from the vendor's data sheet", *path)
    return accel, jerk, derived


def _stricter(name: str, kind: str, yaml_value: float | None, urdf_value: float | None,
              sources: dict[str, str], add, path) -> float | None:
    """The stricter of a YAML and a URDF limit (PLEM312 when the YAML's is looser)."""
    if urdf_value is not None and urdf_value <= 0:
        urdf_value = None  # no limit given (URDFs write effort="0")
    if yaml_value is None:
        if urdf_value is not None:
            sources[kind] = "urdf"
        return urdf_value
    if urdf_value is None or yaml_value <= urdf_value:
        sources[kind] = "joint_limits.yaml"
        return yaml_value
    sources[kind] = "urdf"
    if yaml_value <= urdf_value * (1 + LOOSER_TOLERANCE):  # the same value, rounded
        return urdf_value
    add("PLEM312", f"max_{kind} of '{name}' is looser than the URDF <limit {kind}=>",
        "joint_limits.yaml may tighten the URDF's limits, never loosen them",
        f"joint_limits.yaml gives max_{kind}: {yaml_value:g}, the URDF {kind}="
        f"\"{urdf_value:g}\"",
        f"The runtime uses the stricter, the URDF's {urdf_value:g}; fix whichever is wrong",
        *path, f"max_{kind}")
    return urdf_value


def example_entries(model: RobotModel | None, shown: int = 2) -> str:
    """The spec's form of config/joint_limits.yaml, filled from the URDF <limit>s where the
    model is known (acceleration and jerk as the derived defaults), for a finding's HOW."""
    out = ["joint_limits:"]
    joints = [model.joints[j] for j in model.actuated] if model is not None else []
    for j in joints[:shown]:
        vel = j.velocity if j.velocity else 1.0
        out.append(f"  {j.name}:")
        if j.type != "continuous" and j.lower is not None and j.upper is not None:
            out += [f"    min_position: {j.lower:.4g}", f"    max_position: {j.upper:.4g}"]
        else:
            out.append("    has_position_limits: false   # continuous")
        out += [f"    max_velocity: {vel:.4g}",
                f"    max_acceleration: {vel / DERIVED_ACCEL_TIME:.4g}",
                f"    max_jerk: {vel / DERIVED_ACCEL_TIME / DERIVED_JERK_TIME:.4g}"]
    if not joints:
        out += ["  <joint>:", "    min_position: <rad>", "    max_position: <rad>",
                "    max_velocity: <rad/s>", "    max_acceleration: <rad/s^2>",
                "    max_jerk: <rad/s^3>"]
    elif len(joints) > shown:
        out.append(f"  # ... and {', '.join(j.name for j in joints[shown:])}")
    return "\n".join("        " + line for line in out)


def missing_file_advice(candidates: list[tuple[str, Path]], model: RobotModel | None,
                        used: set[Path] = frozenset()) -> tuple[str, str]:
    """(WHY, HOW) for PLEM109 (no config/joint_limits.yaml): point at a file found elsewhere
    in the package only when the runtime reads it as it is; otherwise say to write one, with
    the expected form inline. ``candidates`` are (display name, path); one in ``used`` (the
    files the URDF's xacro read) comes first: it is the robot's own."""
    candidates = sorted(candidates, key=lambda c: c[1].resolve() not in used)
    readable, other = [], []
    for shown, path in candidates:
        if model is None:  # the URDF did not expand: judge the form alone
            try:
                data, _ = load_file(path)
            except YamlLoadError:
                data = None
            ok = isinstance(data, dict) and isinstance(data.get("joint_limits"), dict)
            (readable if ok else other).append(shown)
            continue
        _, found = load_joint_limits(path, model, display=shown)
        if any(f.severity.value == "error" for f in found):
            other.append(shown)
        else:
            readable.append(shown)
    why = "The file does not exist"
    if readable:
        first = readable[0]
        own = dict(candidates)[first].resolve() in used
        why += (f"; {first} elsewhere in the package is in a form the runtime reads"
                + (" (the URDF's xacro reads it)" if own else "")
                + (f"; so are {', '.join(readable[1:4])}" if len(readable) > 1 else ""))
        pick = "" if own or len(readable) == 1 else "the one for your robot, e.g. "
        return why, (f"Copy {pick}{first} to config/joint_limits.yaml and check its values "
                     "(acceleration and jerk too: the RT driver enforces them)")
    if other:
        reason = "in another format or for other joints" if model is not None else \
            "in another format: no top-level joint_limits: mapping"
        why += f"; found {', '.join(other[:3])} ({reason}): copying it will not do"
    how = ("Write config/joint_limits.yaml in the spec's form, one entry per actuated joint"
           + (" (these values are the URDF <limit>s; acceleration and jerk are only the "
              "derived defaults, set your robot's):\n" if model is not None else ":\n")
           + example_entries(model))
    return why, how
