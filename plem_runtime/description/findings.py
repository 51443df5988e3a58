"""Validation findings and their stable codes: the one place the codes are documented.

A finding is one thing a check found in a description package. It has a stable ``code``
(``PLEMnnn``) that CI scripts can match on, a severity, the spec's WHAT/WHY/HOW text, and a
file and line where one can be known. ``plem validate-description --list-codes`` prints the
table below; ``--json`` emits findings with these fields.

=========  ========  =====================================================================
code       severity  meaning
=========  ========  =====================================================================
PLEM001    error     package name not found on the package path
PLEM002    error     path given is not a description package (no package.xml)
PLEM003    error     package.xml is unreadable or has no <name>
PLEM004    error     a file or folder cannot be read (permissions, symlink loop, binary)
PLEM101    error     no urdf/*.urdf.xacro (with a rename hint for *.urdf / *.xacro)
PLEM102    error     more than one urdf/*.urdf.xacro
PLEM103    error     more than one SRDF in srdf/
PLEM104    warning   no urdf/*.ros2_control.xacro (Recommended Pattern; the expanded URDF is checked)
PLEM105    error     the ros2_control xacro is not included by the URDF
PLEM106    error     PLEM_COMPAT_VERSION missing
PLEM107    error     PLEM_COMPAT_VERSION is not SemVer
PLEM108    error     PLEM_COMPAT_VERSION is not compatible with this runtime
PLEM109    error     config/joint_limits.yaml missing
PLEM110    error     an override path (urdf_file:=, srdf_file:=) does not exist
PLEM111    warning   a config file with a near-miss name (config/joint_limits.yml, ...)
PLEM112    error     the package name (the default robot_name) is not a key chunk [A-Za-z0-9_]
PLEM201    error     xacro failed to expand the URDF or SRDF
PLEM202    error     the xacro needs an argument (not independently executable)
PLEM203    error     the expanded URDF is not valid XML or not a <robot>
PLEM204    error     URDF structure: duplicate names, unknown links, no single root, cycles
PLEM205    error     no <ros2_control> tag
PLEM206    error     ros2_control plugin is not hardware/HardwareInterface nor registered
PLEM207    warning   ros2_control plugin is a deprecated alias (fake_components/...)
PLEM208    error     an actuated joint is not declared in <ros2_control>
PLEM209    error     <ros2_control> declares a joint that is not a URDF joint
PLEM210    warning   prefix:= is not supported (no prefix arg, or a name does not take it)
PLEM211    error     DOF outside the supported set (6, 7)
PLEM212    error     a joint type the runtime does not support (planar, floating)
PLEM213    warning   a ros2_control joint declares no command or no state interface
PLEM214    error     a joint is declared in more than one <ros2_control> block
PLEM215    error     a mimic joint's multiplier or offset is beyond 100 (absurd: inf follows)
PLEM216    error     a mimic joint mimics no joint, a joint that does not move, or a cycle
PLEM217    warning   a mimic joint mimics a mimic joint (resolved to the joint that moves)
PLEM218    error     $(find pkg) names another package, though this one holds the same file (renamed in package.xml?); a warning when pkg is not a built-in
PLEM220    error     a collision mesh is not a regular file, is larger than 64 MiB, or cannot be read
PLEM301    error     joint_limits.yaml is not valid YAML, is empty, or is not a mapping
PLEM302    error     joint_limits.yaml has no entry for an actuated joint
PLEM303    error     joint_limits.yaml has an entry for a joint that is not actuated
PLEM304    error     a limit is not a positive number (or not a number)
PLEM305    error     min_position is not below max_position
PLEM306    warning   joint_limits position range is wider than the URDF <limit> (stricter used)
PLEM307    warning   a limit is given but its has_*_limits flag is false (ROS2 ignores it)
PLEM308    error     no velocity limit in joint_limits.yaml nor the URDF
PLEM309    warning   no acceleration or jerk limit: the runtime uses a derived default
PLEM310    warning   an unknown key in a joint's entry (a typo such as max_velocty)
PLEM311    warning   a position range for a continuous joint (ignored: it turns freely)
PLEM312    warning   a velocity or effort limit looser than the URDF <limit> (stricter used)
PLEM313    error     a revolute or prismatic joint has no position range (neither file gives both bounds)
PLEM401    error     controllers.yaml is not valid YAML or not in the ros2_control format
PLEM402    error     a controller names a joint that is not in the URDF
PLEM403    error     a controller uses an interface the ros2_control block does not offer
PLEM404    warning   a controller type this runtime does not run
PLEM405    warning   a controller parameter this runtime does not implement (ignored)
PLEM406    error     a controller name is not a key chunk [A-Za-z0-9_]
PLEM501    error     SRDF is not valid XML, or not a <robot>
PLEM502    error     an SRDF group references a link, joint, chain or subgroup that does not exist
PLEM503    error     a group_state is out of the joint limits or names an unknown joint/group
PLEM504    error     disable_collisions names a link that does not exist
PLEM505    warning   an SRDF element this runtime does not use (kept, ignored)
PLEM506    warning   the SRDF names a different robot than the URDF
PLEM507    warning   an SRDF group is not a serial chain (no IK or pose goals for it)
PLEM601    error     kinematics.yaml is not valid YAML or not a mapping of groups
PLEM602    error     a kinematics group that is not an SRDF group
PLEM603    warning   kinematics.yaml without an SRDF (it is not used)
PLEM604    error     a kinematics parameter of the wrong type or range
PLEM701    error     simulator:=mujoco: MuJoCo cannot build the model (or is not installed)
PLEM702    warning   simulator:=mujoco: the MuJoCo model leaves out part of the URDF (a mesh, a mimic, a mass)
=========  ========  =====================================================================
"""

from __future__ import annotations

import enum

import msgspec

from plem_runtime.errors import format_block


class Severity(str, enum.Enum):
    ERROR = "error"
    WARNING = "warning"


def _parse_table(doc: str) -> dict[str, tuple[Severity, str]]:
    table: dict[str, tuple[Severity, str]] = {}
    for line in doc.splitlines():
        if line.startswith("PLEM"):
            code, severity, meaning = line.split(None, 2)
            table[code] = (Severity(severity), meaning.strip())
    return table


#: code -> (default severity, meaning), parsed from the module docstring so the table a user
#: reads and the one the code uses cannot drift apart.
CODES: dict[str, tuple[Severity, str]] = _parse_table(__doc__ or "")


class Finding(msgspec.Struct, frozen=True, kw_only=True):
    """One thing a check found."""

    code: str
    severity: Severity
    title: str
    what: str
    why: str
    how: str
    file: str | None = None
    line: int | None = None

    def render(self) -> str:
        return format_block(
            self.severity.value.upper(), self.title, self.what, self.why, self.how,
            file=self.file, line=self.line, code=self.code,
        )


def finding(code: str, title: str, *, what: str, why: str, how: str,
            file: object = None, line: int | None = None,
            severity: Severity | None = None) -> Finding:
    """Build a finding; the severity defaults to the one the code table gives."""
    if code not in CODES:
        raise KeyError(f"finding code {code} is not documented in plem_runtime.description.findings")
    return Finding(
        code=code, severity=severity or CODES[code][0], title=title, what=what, why=why,
        how=how, file=str(file) if file is not None else None, line=line,
    )


#: Names a finding's text lists at most (the rest counted): a URDF of 10,000 joints put
#: every one of them into each of 10,000 findings (7.8 MB of output).
LISTED = 10


def listed(names, limit: int = LISTED) -> str:
    """``a, b, c`` for a message, at most ``limit`` names, then ``and N more``."""
    names = [str(n) for n in names]
    if len(names) <= limit:
        return ", ".join(names)
    return f"{', '.join(names[:limit])} and {len(names) - limit} more"


def first_of_each(findings: list, limit: int) -> list:
    """At most ``limit`` of ``findings`` (all when ``limit`` is 0 or less), in their order:
    the first of each code always among them (the one DOF error of a 10,000-joint URDF is
    not hidden behind 10,000 of another code), the rest filled in from the start."""
    if limit <= 0 or len(findings) <= limit:
        return list(findings)
    keep: set[int] = set()
    codes: set = set()
    for i, f in enumerate(findings):
        if f.code not in codes:
            codes.add(f.code)
            keep.add(i)
    for i in range(len(findings)):
        if len(keep) >= limit:
            break
        keep.add(i)
    return [f for i, f in enumerate(findings) if i in keep]


def has_errors(findings) -> bool:
    return any(f.severity is Severity.ERROR for f in findings)
