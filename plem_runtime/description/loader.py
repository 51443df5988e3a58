"""A description package, loaded and checked: the model every later part stands on.

:func:`validate` runs every check of the spec's "Validation Rules" and "Cross-File
Consistency" sections and collects all findings, never stopping at the first one.
:func:`load` does the same and raises :class:`~plem_runtime.errors.DescriptionError` when any
finding is an error; ``plem-launch`` uses it, ``plem validate-description`` prints the report.

    >>> report = validate("wim_description")
    >>> report.ok, report.description.model.dof
    (True, 6)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from plem_runtime import key_chunks
from plem_runtime.description.controllers_config import ControllersConfig, load_controllers
from plem_runtime.description.discovery import PackageFiles, discover, walk
from plem_runtime.errors import DescriptionError, PackageNotFoundError
from plem_runtime.description.findings import Finding, Severity, finding, has_errors, listed
from plem_runtime.description.joint_limits import (
    JointLimits, load_joint_limits, missing_file_advice)
from plem_runtime.description.kinematics_config import KinematicsConfig, load_kinematics
from plem_runtime.description.macro_origin import explain as explain_macro_origin
from plem_runtime.description.mesh_files import MESH_MAX_BYTES, MESHES_MAX_BYTES, mesh_problem
from plem_runtime.description.package_path import Package, PackagePath, resolve_mesh
from plem_runtime.plugins import BUILTIN_HARDWARE, DEPRECATED_ALIASES, HARDWARE_GROUP, installed
from plem_runtime.supported_dofs import SUPPORTED_DOFS
from plem_runtime.description.srdf import Srdf, SrdfError, group_chain, parse_srdf
from plem_runtime.description.urdf_model import (
    ACTUATED_TYPES, MIMIC_MAX_MULTIPLIER, MIMIC_MAX_OFFSET, RobotModel, UrdfError, parse_urdf)
from plem_runtime.description.xacro_expand import (
    XacroError, expand, line_of, package_relative, root_arg_default)

#: The prefix used to check prefix support (PLEM210): the URDF is expanded once more with
#: it. (``BUILTIN_HARDWARE``, the RT driver's plugin name, is plem_runtime.plugins'.)
PREFIX_PROBE = "plemprobe_"


@dataclass
class Description:
    """Everything read from a package. Fields after ``model`` are None when absent."""

    package: Package
    files: PackageFiles
    urdf_xml: str
    model: RobotModel
    limits: dict[str, JointLimits]
    srdf: Srdf | None = None
    srdf_xml: str | None = None
    controllers: ControllersConfig | None = None
    kinematics: KinematicsConfig | None = None

    @property
    def robot_name(self) -> str:
        """The default robot name: the package name without ``_description``."""
        return self.package.name.removesuffix("_description")


@dataclass
class Report:
    """The result of :func:`validate`. ``description`` is None when the package could not be
    read far enough to build a model."""

    package: str
    findings: list[Finding] = field(default_factory=list)
    description: Description | None = None
    #: Where the package was found (None only when it was not found at all).
    path: Path | None = None

    @property
    def ok(self) -> bool:
        return not has_errors(self.findings)

    @property
    def errors(self) -> list[Finding]:
        return [f for f in self.findings if f.severity is Severity.ERROR]

    @property
    def warnings(self) -> list[Finding]:
        return [f for f in self.findings if f.severity is Severity.WARNING]


def validate(ref: str, *, urdf_file: str | None = None, srdf_file: str | None = None,
            package_path: PackagePath | None = None, prefix_probe: bool = True,
            mock_hardware: bool = False) -> Report:
    """Resolve, discover, expand and check a package; every finding is collected.

    ``mock_hardware`` (``use_mock_hardware:=true``): every <ros2_control> block will run on
    the RT driver's simulated arm, so its plugin need not be installed."""
    pp = package_path or PackagePath()
    report = Report(package=ref)
    try:
        pkg = pp.resolve(ref)
    except PackageNotFoundError as exc:
        report.findings.append(finding(exc.code or "PLEM001", exc.title, what=exc.what,
                                       why=exc.why, how=exc.how, file=exc.file))
        return report
    report.package = pkg.name
    report.path = pkg.path
    _check_package_name(pkg, report.findings)
    files, found = discover(pkg, urdf_file=urdf_file, srdf_file=srdf_file)
    report.findings += found
    checker = _Checker(pp, pkg, files, report.findings, mock_hardware=mock_hardware)
    if files.urdf is None:
        checker.missing_joint_limits(None)
        return report
    model, urdf_xml = checker.urdf(prefix_probe)
    checker.recommended_pattern(model)
    checker.missing_joint_limits(model)
    if model is None:
        return report
    checker.meshes(model)
    limits = checker.joint_limits(model)
    controllers = checker.controllers(model)
    srdf, srdf_xml = checker.srdf(model, limits)
    kinematics = checker.kinematics(srdf)
    report.description = Description(
        package=pkg, files=files, urdf_xml=urdf_xml, model=model, limits=limits,
        srdf=srdf, srdf_xml=srdf_xml, controllers=controllers, kinematics=kinematics)
    return report


def load(ref: str, **kw) -> tuple[Description, list[Finding]]:
    """Like :func:`validate`, but raise DescriptionError (with every error) when the package
    has errors. Returns the description and the warnings."""
    report = validate(ref, **kw)
    if not report.ok or report.description is None:
        errors = report.errors
        first = errors[0] if errors else None
        raise DescriptionError(
            first.title if first else f"Package '{ref}' cannot be loaded",
            what=first.what if first else "", why=first.why if first else "",
            how=first.how if first else "", file=first.file if first else None,
            code=first.code if first else None, findings=errors)
    return report.description, report.warnings


class _Locator:
    """Where a name is written in the xacro sources that went into the expanded URDF.

    Expanded URDF has no useful line numbers, so a finding about joint ``joint3`` searches the
    sources for ``"joint3"`` (or ``}joint3"`` after a ``${prefix}``, or ``>joint3<``). Names
    built from other expressions are not found, and the finding then names only the file.

    The sources are indexed once (every text between two quotes, between a ``}`` and a
    quote, and between ``>`` and ``<``: the first place of each), so a lookup costs the
    same for the ten-thousandth joint as for the first: scanning every line for each
    finding took 40 of the 47 s of a package with 10,000 joints. A name with one of those
    characters in it is looked up by the scan, as before."""

    _SPECIAL = frozenset('"}<>')

    def __init__(self, files: PackageFiles, sources: list[Path], show=None) -> None:
        self.files = files
        self.show = show or files.display
        self.sources = [p for p in dict.fromkeys(sources) if p.name.endswith(".xacro")
                        or p.name.endswith(".urdf")]
        self._text: dict[Path, list[str]] = {}
        self._index: dict[str, tuple[Path, int]] | None = None

    def _lines(self, path: Path) -> list[str]:
        if path not in self._text:
            try:
                self._text[path] = path.read_text(errors="replace").splitlines()
            except OSError:
                self._text[path] = []
        return self._text[path]

    def _build_index(self) -> dict[str, tuple[Path, int]]:
        index: dict[str, tuple[Path, int]] = {}
        for path in self.sources:
            for number, line in enumerate(self._lines(path), 1):
                at = (path, number)
                quotes = [i for i, c in enumerate(line) if c == '"']
                for a, b in zip(quotes, quotes[1:]):  # "needle"
                    index.setdefault(line[a + 1:b], at)
                for b in quotes:  # }needle"
                    brace = line.rfind("}", 0, b)
                    if brace >= 0 and '"' not in line[brace + 1:b]:
                        index.setdefault(line[brace + 1:b], at)
                start = line.find(">")
                while start >= 0:  # >needle<
                    end = line.find("<", start + 1)
                    if end < 0:
                        break
                    if ">" not in line[start + 1:end]:
                        index.setdefault(line[start + 1:end], at)
                    start = line.find(">", start + 1)
        return index

    def __call__(self, needle: str, default: str | None) -> tuple[str | None, int | None]:
        if not self._SPECIAL.intersection(needle):
            if self._index is None:
                self._index = self._build_index()
            hit = self._index.get(needle)
            return (self.show(hit[0]), hit[1]) if hit else (default, None)
        patterns = (f'"{needle}"', f'}}{needle}"', f">{needle}<")
        for path in self.sources:
            for number, line in enumerate(self._lines(path), 1):
                if any(p in line for p in patterns):
                    return self.show(path), number
        return default, None


class _Checker:
    """The checks that need the expanded URDF; each appends to ``findings``."""

    def __init__(self, pp: PackagePath, pkg: Package, files: PackageFiles,
                 findings: list[Finding], *, mock_hardware: bool = False) -> None:
        self.pp, self.pkg, self.files, self.findings = pp, pkg, files, findings
        self.mock_hardware = mock_hardware
        self.locate = _Locator(files, [])
        self.expansion = None

    def show(self, path: Path) -> str:
        """A file for a message: package-relative in this package, ``<package>/<path>`` in
        another package, else as it is."""
        return package_relative(path, self.files.root)

    def add(self, code: str, title: str, what: str, why: str, how: str, file=None,
            line=None, at: str | None = None) -> None:
        """Add a finding; ``at`` is a name to look up in the URDF sources for file:line."""
        if at is not None:
            file, line = self.locate(at, file)
        self.findings.append(finding(code, title, what=what, why=why, how=how, file=file,
                                     line=line))

    def _from_error(self, exc) -> None:
        file = exc.file
        if file and Path(file).is_absolute():
            file = self.show(Path(file))  # a vendor file: <package>/<path>
        self.findings.append(finding(exc.code or "PLEM201", exc.title, what=exc.what,
                                     why=exc.why, how=exc.how, file=file, line=exc.line))

    # URDF and ros2_control ----------------------------------------------------------------
    def urdf(self, prefix_probe: bool) -> tuple[RobotModel | None, str]:
        files = self.files
        shown = files.display(files.urdf)
        self.mappings: dict[str, str] = {}
        while True:
            try:
                expansion = expand(files.urdf, self.pp, self.mappings, display_name=shown)
                break
            except XacroError as exc:
                if not any(f.title == exc.title for f in self.findings):
                    self._from_error(exc)
                default = root_arg_default(files.urdf, exc.missing_arg) \
                    if exc.missing_arg and exc.missing_arg not in self.mappings else None
                if default is None:
                    return None, ""
                # Go on with the declared default, so the report covers the rest of the
                # package too; the PLEM202 error above still fails the validation.
                self.mappings[exc.missing_arg] = default
        try:
            model, found = parse_urdf(expansion.xml, file=shown)
        except UrdfError as exc:
            self.findings.extend(exc.findings)
            return None, ""
        self.findings += found
        self.expansion = expansion
        self.locate = _Locator(files, [files.urdf, *expansion.includes], self.show)
        included = set(expansion.includes)
        for rc_file in files.ros2_control:
            if rc_file.resolve() not in included:
                self.add("PLEM105", f"{files.display(rc_file)} is not included by the URDF",
                         "The URDF includes the ros2_control xacro and calls its macro",
                         f"{shown} never includes {files.display(rc_file)}",
                         f"Add <xacro:include filename=\"$(find {self.pkg.name})/"
                         f"{files.display(rc_file)}\"/> and call its macro with "
                         "prefix=\"$(arg prefix)\"", file=shown)
        self._renamed(expansion)
        self._ros2_control(model, shown)
        self._mimics(model, shown)
        self._dof(model, shown)
        if prefix_probe:
            self._prefix(model, shown)
        return model, expansion.xml

    def _renamed(self, expansion) -> None:
        """PLEM218: a ``$(find name)`` that resolved to another package, where this package
        looks like the one meant: it holds the same file, or its folder is named ``name``.
        The sign of a package renamed in package.xml whose xacro still names the old name.
        With ROS2, such a name is not found unless that other package is installed too: an
        error when it resolved to a built-in package (always here, never in ROS2), a warning
        when to a package on the user's own path (ROS2 would read that one too)."""
        own = self.pkg.path
        for name, other in expansion.packages.items():
            if name == self.pkg.name or other.path == own:
                continue
            shared = []
            for inc in expansion.includes:
                try:
                    rel = inc.relative_to(other.path)
                except ValueError:
                    continue
                if (own / rel).is_file():
                    shared.append(str(rel))
            if not shared and own.name != name:
                continue
            where = f"the built-in package '{name}'" if other.source == "built-in" else \
                f"the package '{name}' found through {other.source}"
            signs = []
            if own.name != self.pkg.name and own.name == name:
                signs.append(f"this package's folder is named '{name}'")
            if shared:
                signs.append(f"this package holds {', '.join(shared[:3])} too, and the "
                             f"include reads the copy in {other.path} instead")
            needle = f"$(find {name})"
            file, line = next(((self.show(f), n) for f in [self.files.urdf, *expansion.includes]
                               if f.is_relative_to(own) and (n := line_of(f, [needle]))),
                              (self.show(self.files.urdf), None))
            self.findings.append(finding(
                "PLEM218", f"{needle} resolves to {where}, not to this package "
                           f"'{self.pkg.name}'",
                what=f"$(find ...) in a package's own xacro names the package itself, as its "
                     f"package.xml does ('{self.pkg.name}')",
                why=f"{needle} resolved to {other.path} ({other.source}); "
                    + "; ".join(signs) + ": was the package renamed in package.xml?",
                how=f"Write $(find {self.pkg.name}) in the xacro files of this package (or "
                    f"give package.xml back the name '{name}'); to use {name}'s files on "
                    "purpose, do not keep copies of them under the same paths",
                file=file, line=line,
                severity=None if other.source == "built-in" else Severity.WARNING))

    def missing_joint_limits(self, model: RobotModel | None) -> None:
        """Rewrite discovery's PLEM109 with advice that fits what the package holds."""
        at = next((i for i, f in enumerate(self.findings) if f.code == "PLEM109"), None)
        if at is None:
            return
        root = self.files.root
        candidates = [(str(p.relative_to(root)), p)
                      for p in sorted(walk(root, "joint_limits.yaml"))]
        used = set(self.expansion.includes) if self.expansion else set()
        why, how = missing_file_advice(candidates, model, used)
        self.findings[at] = msgspec.structs.replace(self.findings[at], why=why, how=how)

    def recommended_pattern(self, model: RobotModel | None) -> None:
        """PLEM104: no urdf/*.ros2_control.xacro. The spec recommends the separate file, but
        what matters is the block in the expanded URDF (checked by PLEM205-PLEM214), so a
        vendor macro that emits a valid block passes with this warning."""
        files = self.files
        if files.ros2_control or files.urdf_overridden:
            return
        if model is not None and model.ros2_control:
            block = model.ros2_control[0]
            emitted = self.expansion.ros2_control_macros if self.expansion else []
            sources = [emitted[0][1]] if emitted else self.locate.sources
            where = files.display(files.urdf)
            for path in sources:
                line = line_of(path, ("<ros2_control",))
                if line:
                    where = f"{self.show(path)}:{line}"
                    break
            why = (f"Found no urdf/*.ros2_control.xacro; the expanded URDF's <ros2_control "
                   f"name=\"{block.name}\"> comes from {where}, and is checked as it is")
        elif model is not None:
            why = "Found no urdf/*.ros2_control.xacro, and the expanded URDF has no " \
                  "<ros2_control> block (PLEM205)"
        else:
            why = "Found no urdf/*.ros2_control.xacro"
        self.add("PLEM104", f"No urdf/*.ros2_control.xacro in package '{self.pkg.name}' "
                            "(the spec's Recommended Pattern)",
                 "Recommended Pattern: the hardware interface is a macro with a prefix "
                 "parameter in its own urdf/<name>.ros2_control.xacro, included by the URDF",
                 why,
                 "Nothing is required when the block above is right. To follow the pattern, "
                 "move the block into urdf/<name>.ros2_control.xacro (`plem create-description` "
                 "writes one) and include it from the URDF", file="urdf/")

    def _ros2_control(self, model: RobotModel, shown: str) -> None:
        """The <ros2_control> blocks of the expanded URDF: PLEM205 when there is none, then
        their plugins and the joints they declare."""
        if not model.ros2_control:
            self.add("PLEM205", "No <ros2_control> tag in the URDF",
                     "A <ros2_control name=... type=\"system\"> block declaring every actuated "
                     "joint", f"The expanded {shown} has none",
                     "Include urdf/<name>.ros2_control.xacro and call its macro (see the "
                     "spec's ros2_control.xacro pattern)", file=shown)
            return
        self._plugins(model, shown)
        self._declared_joints(model, shown)

    def _plugins(self, model: RobotModel, shown: str) -> None:
        """PLEM206, PLEM207: each block's plugin is the RT driver's, a registered one, or a
        deprecated alias (none is checked with mock hardware)."""
        registered: dict | None = None
        for block in model.ros2_control:
            plugin = block.plugin
            if plugin == BUILTIN_HARDWARE or self.mock_hardware:
                continue  # with mock hardware, every block runs on the simulated arm
            if registered is None:
                registered = installed(HARDWARE_GROUP)
            if plugin in DEPRECATED_ALIASES:
                self.add("PLEM207", f"ros2_control '{block.name}' uses the deprecated plugin "
                                    f"{plugin}",
                         f"A current plugin name ({DEPRECATED_ALIASES[plugin]})",
                         f"<plugin>{plugin}</plugin> is a legacy alias",
                         f"Replace it with {DEPRECATED_ALIASES[plugin]}, or with "
                         f"{BUILTIN_HARDWARE} to drive the RT driver", file=shown,
                         at=plugin)
                continue
            if plugin in registered:
                continue
            known = ", ".join(sorted({BUILTIN_HARDWARE, *registered}))
            why = f"<plugin>{plugin or '(empty)'}</plugin> is neither; installed: {known}"
            how = (f"Use <plugin>{BUILTIN_HARDWARE}</plugin>, or install the Python package "
                   f"that registers '{plugin}' in [project.entry-points.\"{HARDWARE_GROUP}\"]"
                   ", or run it in simulation with use_mock_hardware:=true")
            origin = explain_macro_origin(self.expansion, self.show)
            if origin:
                why += f". {origin}"
                how = ("A redefinition cannot replace a macro that the vendor defines inside "
                       "another macro's body. Keep the vendor's block: run it in simulation "
                       "with use_mock_hardware:=true (any plugin), set the vendor macro's "
                       "argument that leaves its block out and write your own block, or "
                       f"install the Python package that registers '{plugin}' under "
                       f"'{HARDWARE_GROUP}' (README: Migrating a vendor package)")
            self.add("PLEM206", f"Unknown hardware plugin '{plugin}' in ros2_control "
                                f"'{block.name}'",
                     f"The plugin is {BUILTIN_HARDWARE} (the RT driver) or registered under "
                     f"the entry-point group '{HARDWARE_GROUP}'", why, how,
                     file=shown, at=plugin or "plugin")

    def _declared_joints(self, model: RobotModel, shown: str) -> None:
        """PLEM208, PLEM209, PLEM213, PLEM214: the blocks declare each actuated joint once,
        only URDF joints, each with a command and a state interface."""
        declared = {}
        for block in model.ros2_control:
            for j in block.joints:
                if j.name in declared:
                    self.add("PLEM214", f"Joint '{j.name}' is declared in more than one "
                                        "<ros2_control> block",
                             "Each joint belongs to one hardware interface",
                             f"'{j.name}' appears in "
                             f"{', '.join(b.name for b in model.ros2_control if j.name in {x.name for x in b.joints})}",
                             "Keep one block: set the vendor macro's argument that leaves its "
                             "block out (generate_ros2_control_tag, ros2_control, ...), or drop "
                             "your own block and keep the vendor's (use_mock_hardware:=true "
                             "simulates any plugin)", file=shown)
                declared.setdefault(j.name, j)
        for name in model.actuated:
            if name not in declared:
                self.add("PLEM208", f"Actuated joint '{name}' is not declared in <ros2_control>",
                         "All actuated joints are declared in the ros2_control block",
                         f"Declared: {listed(declared) or 'none'}",
                         f"Add <joint name=\"${{prefix}}{name}\"> with its command and state "
                         "interfaces to the ros2_control xacro", file=shown, at=name)
        for name, joint in declared.items():
            if name not in model.joints:
                self.add("PLEM209", f"<ros2_control> declares joint '{name}', which is not a "
                                    "URDF joint",
                         "ros2_control joints are URDF joints",
                         f"URDF actuated joints: {listed(model.actuated)}",
                         "Fix the joint name, or remove it from the ros2_control xacro",
                         file=shown, at=name)
            elif not joint.command_interfaces or not joint.state_interfaces:
                missing = "command" if not joint.command_interfaces else "state"
                self.add("PLEM213", f"ros2_control joint '{name}' declares no {missing} "
                                    "interface",
                         "Each joint declares command and state interfaces",
                         f"No <{missing}_interface> for '{name}'",
                         f"Add <{missing}_interface name=\"position\"/>", file=shown, at=name)

    def _mimics(self, model: RobotModel, shown: str) -> None:
        """PLEM215-PLEM217: a mimic joint's numbers and what it mimics. robot_state_publisher
        computes ``multiplier * position + offset`` for its frame on /tf: 1e308 made it
        infinite (a math domain error for every joint's tf), and a mimic of a missing joint,
        of a mimic cycle or of a fixed joint had its frame vanish without a word."""
        cycles: set[frozenset] = set()
        for j in model.joints.values():
            if j.mimic is None or j.type not in ACTUATED_TYPES:
                continue  # <mimic> on a fixed joint: URDF parsers ignore it
            for what, value, bound in (("multiplier", j.mimic_multiplier, MIMIC_MAX_MULTIPLIER),
                                       ("offset", j.mimic_offset, MIMIC_MAX_OFFSET)):
                if abs(value) > bound:
                    self.add("PLEM215", f"Mimic joint '{j.name}' has {what} {value:g}",
                             f"A mimic {what} from -{bound:g} to {bound:g} (a linkage or a "
                             "gear coupling is within a few units)",
                             f"{what} {value:g} (its position is {j.mimic_multiplier:g} x "
                             f"{j.mimic} + {j.mimic_offset:g}): absurd for a linkage, and "
                             "infinite once it passes 1.8e308",
                             f"Fix the {what} of <mimic joint=\"{j.mimic}\"> in joint "
                             f"'{j.name}'", file=shown, at=j.name)
            target = model.joints.get(j.mimic)
            if target is None:
                self.add("PLEM216", f"Mimic joint '{j.name}' mimics '{j.mimic}', which is not "
                                    "a joint", "<mimic joint=...> names a joint of the URDF",
                         f"No joint '{j.mimic}': the frame of '{j.child}' would never be on "
                         "/tf", "Fix the name (with its ${prefix})", file=shown, at=j.name)
                continue
            if target.type not in ACTUATED_TYPES:
                self.add("PLEM216", f"Mimic joint '{j.name}' mimics '{j.mimic}', which does "
                                    "not move", "A mimic joint follows a revolute, prismatic "
                                                "or continuous joint",
                         f"'{j.mimic}' is {target.type}: no joint state moves it, so the "
                         f"frame of '{j.child}' would never be on /tf",
                         f"Mimic the joint that moves, or make '{j.name}' fixed", file=shown,
                         at=j.name)
                continue
            if target.mimic is None:
                continue
            chain = model.mimic_chain(j.name)
            last = chain[-1]
            names = [x.name for x in chain]
            if last.mimic is not None and last.name in names[:-1]:  # a cycle
                start = names.index(last.name)
                members = frozenset(names[start:])
                if members in cycles:
                    continue
                cycles.add(members)
                loop = " -> ".join(names[start:])
                self.add("PLEM216", f"Mimic joint '{last.name}' is in a mimic cycle",
                         "Each mimic joint follows, in the end, a joint that moves",
                         f"The mimics go round: {loop}"
                         + (f" ('{j.name}' leads into it)" if start else "")
                         + "; none of their frames would be on /tf",
                         "Make one of them mimic the joint that moves", file=shown,
                         at=last.name)
                continue
            resolved = model.mimic_source(j.name)
            if resolved is None:
                continue  # its chain ends at a missing or fixed joint: that one's finding
            source, multiplier, offset = resolved
            self.add("PLEM217", f"Mimic joint '{j.name}' mimics '{j.mimic}', itself a mimic "
                                "joint",
                     "A mimic joint mimics the joint that moves (ROS2's robot_state_publisher "
                     "resolves a mimic of a mimic only in some name orders)",
                     f"Resolved as MoveIt does: {' -> '.join(names)}, so '{j.name}' = "
                     f"{multiplier:g} x {source} + {offset:g}",
                     f"Nothing is needed here; for ROS2 tools, write <mimic joint=\"{source}\" "
                     f"multiplier=\"{multiplier:g}\" offset=\"{offset:g}\"/>", file=shown,
                     at=j.name)

    def _dof(self, model: RobotModel, shown: str) -> None:
        if model.dof in SUPPORTED_DOFS:
            return
        supported = ", ".join(map(str, SUPPORTED_DOFS))
        if model.dof > max(SUPPORTED_DOFS):
            how = ("Robots with 8+ DOF require a custom build of the RT driver (add the DOF to "
                   "SUPPORTED_DOFS in plem_runtime/supported_dofs.py; spec: IPC Compatibility). If "
                   "extra joints are a gripper or an external axis, describe the arm alone")
        else:
            how = "Check that no arm joint is modelled as fixed or as a mimic joint"
        self.add("PLEM211", f"The robot has {model.dof} DOF; the RT driver supports {supported}",
                 f"DOF = {supported} (actuated revolute, prismatic or continuous joints)",
                 f"Actuated joints ({model.dof}): {listed(model.actuated) or 'none'}",
                 how, file=shown)

    def _prefix(self, model: RobotModel, shown: str) -> None:
        try:
            probe = expand(self.files.urdf, self.pp, {**self.mappings, "prefix": PREFIX_PROBE},
                           display_name=shown)
            pmodel, _ = parse_urdf(probe.xml, file=shown)
        except (XacroError, UrdfError) as exc:
            self.add("PLEM210", "The URDF fails with prefix:=...",
                     "The URDF expands with a prefix argument (multi-robot support)",
                     f"Expanding with prefix:={PREFIX_PROBE} failed: "
                     f"{getattr(exc, 'title', exc)}",
                     "Make every name use ${prefix}", file=shown)
            return
        if set(pmodel.joints) == set(model.joints):
            self.add("PLEM210", "The URDF does not support the prefix parameter",
                     "A `prefix` xacro arg (default \"\") that prefixes every joint, link and "
                     "ros2_control name",
                     f"Expanding with prefix:={PREFIX_PROBE} changed no joint name",
                     "Add <xacro:arg name=\"prefix\" default=\"\"/>, name joints and links "
                     "\"${prefix}...\", and pass prefix=\"$(arg prefix)\" to the ros2_control "
                     "macro", file=shown)
            return
        bad = sorted(j for j in pmodel.joints if not j.startswith(PREFIX_PROBE))
        rc_names = [b.name for b in pmodel.ros2_control] + \
                   [j.name for b in pmodel.ros2_control for j in b.joints]
        bad_rc = sorted(n for n in rc_names if not n.startswith(PREFIX_PROBE))
        if bad:
            self.add("PLEM210", "Some joints do not take the prefix",
                     "With prefix:=<p>, every joint name starts with <p>, so two robots with "
                     "different prefixes can share one description",
                     f"Not prefixed with prefix:={PREFIX_PROBE}: {', '.join(bad)}",
                     "Name those joints \"${prefix}...\" (a single robot runs as it is)",
                     file=shown, at=bad[0])
        if bad_rc:
            self.add("PLEM210", "Some ros2_control names do not take the prefix",
                     "With prefix:=<p>, the ros2_control block and its joints start with <p>",
                     f"Not prefixed with prefix:={PREFIX_PROBE}: {', '.join(bad_rc)}",
                     "Use name=\"${prefix}...\" in the ros2_control macro and pass "
                     "prefix=\"$(arg prefix)\" to it", file=shown)

    def meshes(self, model: RobotModel) -> None:
        """PLEM220: each collision mesh found, checked as the planner will read it
        (plem_runtime.description.mesh_files), with ``stat`` only: never opened here. A
        mesh that is not found is no finding: vendor packages are often validated without
        their meshes installed, and the planner names it when it starts, as MoveIt does."""
        shown = self.files.display(self.files.urdf)
        seen: set[str] = set()
        sizes: dict[Path, int] = {}
        for name, link in model.links.items():
            for g in link.collisions:
                if g.kind != "mesh" or not g.mesh or g.mesh in seen:
                    continue
                seen.add(g.mesh)
                path = resolve_mesh(g.mesh, self.pp)
                found = mesh_problem(path) if path is not None else None
                if found is None or found[0] == "missing":
                    continue
                kind, why, size = found
                if kind == "ok":
                    sizes[path] = size
                    if sum(sizes.values()) <= MESHES_MAX_BYTES:
                        continue
                    why = f"with it, the collision meshes add up to " \
                          f"{sum(sizes.values()) / 2 ** 20:.1f} MiB, more than the " \
                          f"{MESHES_MAX_BYTES // 2 ** 20} MiB read for one robot"
                    sizes[path] = 0
                if why:
                    self.add("PLEM220", f"Collision mesh {g.mesh} of link '{name}' cannot be "
                                        "used",
                             "A regular mesh file (STL, OBJ, DAE, ...) of at most "
                             f"{MESH_MAX_BYTES // 2 ** 20} MiB ({MESHES_MAX_BYTES // 2 ** 20} "
                             "MiB for all of a robot's)", why,
                             "Point the filename at the mesh file itself (not a device, FIFO "
                             "or socket); decimate a larger mesh (a collision mesh needs few "
                             "triangles)", file=shown, at=g.mesh)

    # configs ------------------------------------------------------------------------------
    def joint_limits(self, model: RobotModel) -> dict[str, JointLimits]:
        if self.files.joint_limits is None:
            return {}
        limits, found = load_joint_limits(self.files.joint_limits, model,
                                          display=self.files.display(self.files.joint_limits))
        self.findings += found
        return limits

    def controllers(self, model: RobotModel) -> ControllersConfig | None:
        if self.files.controllers is None:
            return None
        config, found = load_controllers(self.files.controllers, model,
                                         display=self.files.display(self.files.controllers))
        self.findings += found
        return config

    def srdf(self, model: RobotModel, limits: dict[str, JointLimits]
             ) -> tuple[Srdf | None, str | None]:
        path = self.files.srdf
        if path is None:
            return None, None
        shown = self.files.display(path)
        is_xacro = path.name.endswith(".xacro")
        if is_xacro:
            try:
                text = expand(path, self.pp, display_name=shown).xml
            except XacroError as exc:
                self._from_error(exc)
                return None, None
        else:
            try:
                raw = path.read_bytes()
            except OSError as exc:
                self.add("PLEM004", f"Cannot read {shown}", "A readable SRDF file",
                         exc.strerror or str(exc), "Fix the file's permissions", file=shown)
                return None, None
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError:
                self.add("PLEM501", f"{shown} is not text", "A UTF-8 XML SRDF file",
                         "The file has bytes that are not UTF-8 (binary?)",
                         "Point srdf/ at the right file", file=shown)
                return None, None
        try:
            srdf, found = parse_srdf(text, file=shown)
        except SrdfError as exc:
            self.findings.extend(exc.findings)
            return None, None
        if is_xacro:  # line numbers of expanded text would mislead
            found = [f if f.line is None else _without_line(f) for f in found]
        self.findings += found
        _check_srdf(srdf, model, limits, shown, None if is_xacro else srdf, self.add)
        return srdf, text

    def kinematics(self, srdf: Srdf | None) -> KinematicsConfig | None:
        path = self.files.kinematics
        if path is None:
            return None
        shown = self.files.display(path)
        config, lines, found = load_kinematics(path, display=shown)
        self.findings += found
        if config is None:
            return None
        if srdf is None:
            if self.files.srdf is None:
                self.add("PLEM603", "kinematics.yaml is present but there is no SRDF",
                         "kinematics.yaml configures the planner, which needs an SRDF",
                         "No srdf/*.srdf: the planner will not start and the file is unused",
                         "Add an SRDF, or remove kinematics.yaml", file=shown)
            return config
        groups = {g.name for g in srdf.groups}
        for group in config.groups:
            if group not in groups:
                self.add("PLEM602", f"kinematics.yaml configures group '{group}', which is not "
                                    "an SRDF group",
                         "All kinematic groups match SRDF groups",
                         f"SRDF groups: {listed(sorted(groups)) or 'none'}",
                         "Rename the group to match the SRDF", file=shown,
                         line=lines.line(group))
        return config


def _check_package_name(pkg: Package, findings: list[Finding]) -> None:
    """PLEM112: the default robot name is the package name without ``_description``, and it
    is the ``{robot}`` of every key (plem_runtime.key_chunks): a package named
    ``**_description`` came up as a robot that took every robot's commands."""
    why = key_chunks.problem(pkg.name)
    if why is None:
        return
    fixed = key_chunks.suggest(pkg.name.removesuffix("_description"))
    findings.append(finding(
        "PLEM112", f"Package name {pkg.name!r:.120} is not a valid name",
        what=f"A package name of {key_chunks.ALLOWED} (ROS2's rule, REP 144): without "
             "_description it is the default robot_name, one chunk of every Zenoh key",
        why=why,
        how=f"Rename the package in package.xml (<name>{fixed or 'my_robot'}_description"
            "</name>) and in its $(find ...) uses", file="package.xml"))


def _without_line(f: Finding) -> Finding:
    return msgspec.structs.replace(f, line=None)


@dataclass(frozen=True)
class _SrdfCheck:
    """What every SRDF check reads: the SRDF, the URDF model and limits, the file shown in
    findings, and ``add`` (``_Checker.add``)."""

    srdf: Srdf
    model: RobotModel
    limits: dict[str, JointLimits]
    shown: str
    with_lines: bool
    add: Callable[..., None]

    def line(self, obj) -> int | None:
        """An element's line, when the SRDF was not expanded from xacro."""
        return getattr(obj, "line", None) if self.with_lines else None

    @property
    def groups(self) -> dict:
        return {g.name: g for g in self.srdf.groups}


def _check_srdf(srdf: Srdf, model: RobotModel, limits: dict[str, JointLimits], shown: str,
                with_lines: Srdf | None, add) -> None:
    """The SRDF against the URDF and the limits: each check of :data:`_SRDF_CHECKS`."""
    check = _SrdfCheck(srdf, model, limits, shown, with_lines is not None, add)
    for step in _SRDF_CHECKS:
        step(check)


def _srdf_robot_name(c: _SrdfCheck) -> None:
    """PLEM506: the SRDF is for another robot."""
    srdf, model = c.srdf, c.model
    if srdf.robot and model.name and srdf.robot != model.name:
        c.add("PLEM506", f"The SRDF is for robot '{srdf.robot}', the URDF is '{model.name}'",
              "<robot name> is the same in the SRDF and the URDF",
              f"SRDF '{srdf.robot}', URDF '{model.name}'", "Make the names match", c.shown)


def _srdf_group_members(c: _SrdfCheck) -> None:
    """PLEM502: a group's chains, joints, links and subgroups exist."""
    links, joints, groups, add, shown = c.model.links, c.model.joints, c.groups, c.add, c.shown
    for g in c.srdf.groups:
        where = f"group '{g.name}'"
        for base, tip in g.chains:
            missing = [lk for lk in (base, tip) if lk not in links]
            if missing:
                add("PLEM502", f"SRDF {where} chain names link '{missing[0]}', which is not in "
                               "the URDF",
                    "Chain base_link and tip_link are URDF links",
                    f"URDF links: {listed(links)}", "Fix the link name", shown, c.line(g))
            elif c.model.chain(base, tip) is None:
                add("PLEM502", f"SRDF {where} chain {base} -> {tip} is not a chain",
                    "tip_link is a descendant of base_link",
                    f"'{tip}' is not below '{base}' in the URDF tree",
                    "Swap or fix base_link and tip_link", shown, c.line(g))
        for j in g.joints:
            if j not in joints:
                add("PLEM502", f"SRDF {where} names joint '{j}', which is not in the URDF",
                    "Group joints are URDF joints",
                    f"URDF actuated joints: {listed(c.model.actuated)}",
                    "Fix the joint name", shown, c.line(g))
        for lk in g.links:
            if lk not in links:
                add("PLEM502", f"SRDF {where} names link '{lk}', which is not in the URDF",
                    "Group links are URDF links", f"URDF links: {listed(links)}",
                    "Fix the link name", shown, c.line(g))
        for sub in g.subgroups:
            if sub not in groups:
                add("PLEM502", f"SRDF {where} names subgroup '{sub}', which is not defined",
                    "Subgroups are groups defined in the SRDF",
                    f"SRDF groups: {listed(groups)}", "Define the group or fix the name",
                    shown, c.line(g))


def _srdf_serial_groups(c: _SrdfCheck) -> None:
    """PLEM507: a group without a <chain> whose joints and links are not one serial chain
    (checked only when its members exist: PLEM502 names the others)."""
    links, joints = c.model.links, c.model.joints
    for g in c.srdf.groups:
        if g.chains:
            continue
        derived = group_chain(c.srdf, c.model, g.name)
        if isinstance(derived, str) and all(
                lk in links for lk in g.links) and all(j in joints for j in g.joints):
            c.add("PLEM507", f"SRDF group '{g.name}' is not a serial chain",
                  "IK, FK and pose goals need a group that is one serial chain (a <chain>, "
                  "or joints/links along one branch), as MoveIt's KDL plugin does",
                  derived[:1].upper() + derived[1:],
                  "Named states and joint goals still plan for it; for IK, give the group a "
                  "<chain base_link=... tip_link=...> or list the joints of one branch",
                  c.shown, c.line(g))


def _srdf_group_states(c: _SrdfCheck) -> None:
    """PLEM503: a group_state's group and joints exist, and its values are in the limits."""
    joints, groups, add, shown = c.model.joints, c.groups, c.add, c.shown
    for s in c.srdf.group_states:
        where = f"group_state '{s.name}'"
        if s.group not in groups:
            add("PLEM503", f"SRDF {where} is for group '{s.group}', which is not defined",
                "group_state group= names an SRDF group", f"SRDF groups: {listed(groups)}",
                "Fix the group name", shown, c.line(s))
        for j, value in s.values.items():
            if j not in joints:
                add("PLEM503", f"SRDF {where} sets joint '{j}', which is not in the URDF",
                    "group_state joints are URDF joints",
                    f"URDF actuated joints: {listed(c.model.actuated)}",
                    "Fix the joint name", shown, c.line(s))
                continue
            lim = c.limits.get(j)
            if lim is None or not lim.has_position_limits:
                continue
            if not math.isfinite(value) or not lim.min_position - 1e-9 <= value <= \
                    lim.max_position + 1e-9:
                add("PLEM503", f"SRDF {where} puts joint '{j}' at {value}, outside its limits",
                    "group_state values are within the joint limits",
                    f"'{j}' is limited to [{lim.min_position:.4f}, {lim.max_position:.4f}]",
                    "Change the value, or the limits in joint_limits.yaml", shown, c.line(s))


def _srdf_disabled_collisions(c: _SrdfCheck) -> None:
    """PLEM504: a disable_collisions pair names links that exist."""
    links = c.model.links
    for p in c.srdf.disable_collisions:
        for lk in (p.link1, p.link2):
            if lk not in links:
                c.add("PLEM504", f"SRDF disable_collisions names link '{lk}', which is not "
                                 "in the URDF",
                      "disable_collisions link1/link2 are URDF links",
                      f"URDF links: {listed(links)}", "Fix or remove the entry", c.shown,
                      c.line(p))


def _srdf_other_elements(c: _SrdfCheck) -> None:
    """PLEM502: virtual joints, end effectors and passive joints name what exists."""
    links, joints, groups, add, shown = c.model.links, c.model.joints, c.groups, c.add, c.shown
    for v in c.srdf.virtual_joints:
        if v.child_link not in links:
            add("PLEM502", f"SRDF virtual_joint '{v.name}' child_link '{v.child_link}' is not "
                           "in the URDF", "virtual_joint child_link is a URDF link",
                f"URDF root link: {c.model.root_link}", "Use the URDF's root link", shown)
    for e in c.srdf.end_effectors:
        if e.parent_link not in links:
            add("PLEM502", f"SRDF end_effector '{e.name}' parent_link '{e.parent_link}' is not "
                           "in the URDF", "end_effector parent_link is a URDF link",
                f"URDF links: {listed(links)}", "Fix the link name", shown)
        for grp in (e.group, e.parent_group):
            if grp and grp not in groups:
                add("PLEM502", f"SRDF end_effector '{e.name}' names group '{grp}', which is "
                               "not defined", "end_effector groups are SRDF groups",
                    f"SRDF groups: {listed(groups)}", "Fix the group name", shown)
    for j in c.srdf.passive_joints:
        if j not in joints:
            add("PLEM502", f"SRDF passive_joint '{j}' is not in the URDF",
                "passive_joint names a URDF joint", f"URDF joints: {listed(joints)}",
                "Fix or remove it", shown)


#: The SRDF checks, in the order their findings are reported.
_SRDF_CHECKS = (_srdf_robot_name, _srdf_group_members, _srdf_serial_groups,
                _srdf_group_states, _srdf_disabled_collisions, _srdf_other_elements)
