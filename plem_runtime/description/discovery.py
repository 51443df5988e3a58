"""Auto-discovery: which files of a description package are used (spec, "Auto-Discovery
Rules"), with no rule loosened.

- URDF: exactly one ``urdf/*.urdf.xacro`` (top level of ``urdf/`` only; ``urdf/inc/`` is for
  included files), or the ``urdf_file:=`` override.
- ros2_control: ``urdf/*.ros2_control.xacro``, the spec's Recommended Pattern. The block is
  checked where it ends up, in the expanded URDF; a package without the file gets a warning.
- SRDF: at most one ``srdf/*.srdf`` or ``srdf/*.srdf.xacro``, or ``srdf_file:=``.
- configs: the exact names ``config/joint_limits.yaml`` (required), ``controllers.yaml`` and
  ``kinematics.yaml``.
- ``PLEM_COMPAT_VERSION``: SemVer, compatible with this runtime (see :mod:`plem_runtime.description.compat`).

A common mistake gets a finding that names the fix (``urdf/robot.urdf`` -> "rename it to
``robot.urdf.xacro``").
"""

from __future__ import annotations

from pathlib import Path

import msgspec

from plem_runtime import PROTOCOL_VERSION
from plem_runtime.description.bounded_read import FileRefused, read_regular, size_text
from plem_runtime.description.compat import MAX_COMPAT_BYTES, is_compatible, parse_semver
from plem_runtime.description.findings import Finding, finding
from plem_runtime.description.package_path import Package
from plem_runtime.description.xacro_expand import XACRO_NAMESPACES

CONFIG_NAMES = ("joint_limits.yaml", "controllers.yaml", "kinematics.yaml")


class PackageFiles(msgspec.Struct, kw_only=True):
    """The files discovery chose, as absolute paths (None where there is none)."""

    package: str
    root: Path
    urdf: Path | None = None
    ros2_control: tuple[Path, ...] = ()
    srdf: Path | None = None
    joint_limits: Path | None = None
    controllers: Path | None = None
    kinematics: Path | None = None
    compat_version: str | None = None
    urdf_overridden: bool = False
    srdf_overridden: bool = False

    def display(self, path: Path | None) -> str | None:
        """``path`` relative to the package root when inside it, for messages."""
        if path is None:
            return None
        try:
            return str(path.relative_to(self.root))
        except ValueError:
            return str(path)


def _list(folder: Path) -> list[Path] | None:
    """Files directly in ``folder`` (sorted), [] when it does not exist, None if unreadable."""
    try:
        if not folder.is_dir():
            return []
        return sorted(p for p in folder.iterdir() if p.is_file())
    except OSError:
        return None


def _unreadable(path: Path, pkg: str) -> Finding:
    return finding(
        "PLEM004", f"Cannot read {path.name}/ in package '{pkg}'",
        what="A readable folder", why=f"Listing '{path}' failed (permissions or a symlink loop)",
        how="Fix the folder's permissions or links", file=str(path))


def _override(value: str, kind: str, arg: str) -> tuple[Path | None, Finding | None]:
    path = Path(value).expanduser()
    try:
        ok = path.is_file()
    except OSError:
        ok = False
    if ok:
        return path.absolute(), None
    return None, finding(
        "PLEM110", f"{kind} override not found: {value}",
        what=f"{arg}:= names an existing {kind} file",
        why=f"'{value}' does not exist or is not a file",
        how=f"Fix the path given to {arg}:=, or drop the argument to auto-discover the "
            f"{kind} in the package")


def discover(pkg: Package, *, urdf_file: str | None = None, srdf_file: str | None = None
             ) -> tuple[PackageFiles, list[Finding]]:
    """The files of ``pkg`` that the runtime uses, and every finding about the choice: the
    URDF and its ros2_control xacros, the SRDF, the configs and PLEM_COMPAT_VERSION."""
    root = pkg.path
    files = PackageFiles(package=pkg.name, root=root)
    findings: list[Finding] = []
    urdf_dir = root / "urdf"
    urdf_listing = _list(urdf_dir)
    if urdf_listing is None:
        findings.append(_unreadable(urdf_dir, pkg.name))
        urdf_listing = []
    _discover_urdf(pkg, files, urdf_listing, urdf_file, findings)
    # ros2_control xacro: the Recommended Pattern; the block itself is checked in the expanded
    # URDF (PLEM205), so a missing file is only a warning (see loader.recommended_pattern).
    files.ros2_control = tuple(p for p in urdf_listing if p.name.endswith(".ros2_control.xacro"))
    _discover_srdf(pkg, files, srdf_file, findings)
    _discover_configs(pkg, files, findings)
    findings += _compat(root, pkg, files)
    return files, findings


def _discover_urdf(pkg: Package, files: PackageFiles, urdf_listing: list[Path],
                   urdf_file: str | None, findings: list[Finding]) -> None:
    """The one ``urdf/*.urdf.xacro``, or the override (PLEM110, PLEM101, PLEM102)."""
    if urdf_file:
        files.urdf, f = _override(urdf_file, "URDF", "urdf_file")
        files.urdf_overridden = True
        if f:
            findings.append(f)
        return
    tops = [p for p in urdf_listing if p.name.endswith(".urdf.xacro")]
    if len(tops) == 1:
        files.urdf = tops[0]
    elif len(tops) > 1:
        names = ", ".join(f"urdf/{p.name}" for p in tops)
        findings.append(finding(
            "PLEM102", f"Multiple URDF files found in package '{pkg.name}'",
            what="Auto-discovery expected exactly one .urdf.xacro file in urdf/ directory",
            why=f"Found {len(tops)} matching files: {names}",
            how="Keep one top-level urdf/*.urdf.xacro (rename included files to *.xacro "
                "or move them to urdf/inc/), or choose one with urdf_file:=/path",
            file="urdf/"))
    else:
        findings.append(_no_urdf(pkg, pkg.path, urdf_listing))


def _discover_srdf(pkg: Package, files: PackageFiles, srdf_file: str | None,
                   findings: list[Finding]) -> None:
    """At most one ``srdf/*.srdf[.xacro]``, or the override (PLEM110, PLEM103, PLEM004)."""
    if srdf_file:
        files.srdf, f = _override(srdf_file, "SRDF", "srdf_file")
        files.srdf_overridden = True
        if f:
            findings.append(f)
        return
    srdf_listing = _list(pkg.path / "srdf")
    if srdf_listing is None:
        findings.append(_unreadable(pkg.path / "srdf", pkg.name))
        srdf_listing = []
    srdfs = [p for p in srdf_listing if p.name.endswith((".srdf", ".srdf.xacro"))]
    if len(srdfs) > 1:
        findings.append(finding(
            "PLEM103", f"Multiple SRDF files found in package '{pkg.name}'",
            what="At most one .srdf or .srdf.xacro file in srdf/",
            why="Found " + ", ".join(f"srdf/{p.name}" for p in srdfs),
            how="Keep one (rename included macros to *.xacro), or choose one with "
                "srdf_file:=/path", file="srdf/"))
    elif srdfs:
        files.srdf = srdfs[0]


def _discover_configs(pkg: Package, files: PackageFiles, findings: list[Finding]) -> None:
    """The configs under their exact names (PLEM111 a near miss, PLEM109 no joint limits,
    PLEM004 an unreadable folder)."""
    config_listing = _list(pkg.path / "config")
    if config_listing is None:
        findings.append(_unreadable(pkg.path / "config", pkg.name))
        config_listing = []
    present = {p.name: p for p in config_listing}
    files.joint_limits = present.get("joint_limits.yaml")
    files.controllers = present.get("controllers.yaml")
    files.kinematics = present.get("kinematics.yaml")
    for name in CONFIG_NAMES:
        if name in present:
            continue
        stem = name.rsplit(".", 1)[0]
        near = [p.name for p in config_listing if p.name != name and
                p.name.lower().replace("-", "_").startswith(stem) and
                p.name.lower().endswith((".yaml", ".yml"))]
        if near:
            findings.append(finding(
                "PLEM111", f"config/{near[0]} is not read: the expected name is config/{name}",
                what=f"Config discovery looks for the exact name config/{name}",
                why=f"Found config/{near[0]}", how=f"Rename it to config/{name}",
                file=f"config/{near[0]}"))
    if files.joint_limits is None:
        # the WHY and HOW depend on what the package holds and on the expanded URDF: the
        # loader fills them in (loader._Checker.missing_joint_limits)
        findings.append(finding(
            "PLEM109", f"No config/joint_limits.yaml in package '{pkg.name}'",
            what="config/joint_limits.yaml holds the safety limits of every actuated joint",
            why="The file does not exist",
            how="Write config/joint_limits.yaml in the spec's form", file="config/"))


def walk(root: Path, suffix: str, limit: int = 2000) -> list[Path]:
    """Files under ``root`` ending in ``suffix`` (bounded, symlink-loop safe)."""
    out: list[Path] = []
    seen = 0
    try:
        for path in root.rglob(f"*{suffix}"):
            seen += 1
            if seen > limit:
                break
            if path.is_file():
                out.append(path)
    except OSError:
        pass
    return out


def _no_urdf(pkg: Package, root: Path, listing: list[Path]) -> Finding:
    plain = [p for p in listing if p.name.endswith(".urdf")]
    xacros = [p for p in listing if p.name.endswith(".xacro")
              and not p.name.endswith(".ros2_control.xacro")]
    title = f"No URDF file found in package '{pkg.name}'"
    what = "Auto-discovery expected exactly one .urdf.xacro file in urdf/ directory"
    tops = [p for p in xacros if _is_top_level(p)]
    if not plain and len(xacros) > 1 and len(tops) == 1:
        xacros = tops  # the others only define macros: the one that builds a robot is the top
    if len(plain) == 1 or (not plain and len(xacros) == 1):
        wrong = (plain or xacros)[0]
        stem = wrong.name[: -len(".urdf")] if wrong in plain else wrong.name[: -len(".xacro")]
        return finding(
            "PLEM101", title, what=what,
            why=f"Found 0 matching files, but found urdf/{wrong.name} (wrong extension)",
            how=f"Rename it to urdf/{stem}.urdf.xacro"
                + (" (a plain URDF is valid xacro)" if wrong in plain else "")
                + ", or use urdf_file:=/path launch argument", file=f"urdf/{wrong.name}")
    # The likeliest vendor top-level file first: one under a robots/ or urdf/ folder.
    elsewhere = sorted((str(p.relative_to(root)) for p in walk(root, ".urdf.xacro")),
                       key=lambda s: ("robot" not in s and "urdf" not in s, len(s), s))
    if elsewhere:
        how = _wrapper_advice(pkg, root / elsewhere[0], elsewhere[0])
        why = f"Found 0 matching files in urdf/; found {', '.join(elsewhere[:4])} elsewhere"
    else:
        others = ", ".join(f"urdf/{p.name}" for p in plain + xacros)
        why = "Found 0 matching files" + (f" (urdf/ holds {others})" if others else
                                          ("" if (root / "urdf").is_dir()
                                           else " (there is no urdf/ directory)"))
        how = (f"Create urdf/{pkg.name.removesuffix('_description')}.urdf.xacro or use "
               "urdf_file:=/path launch argument")
    return finding("PLEM101", title, what=what, why=why, how=how, file="urdf/")


def _compat(root: Path, pkg: Package, files: PackageFiles) -> list[Finding]:
    path = root / "PLEM_COMPAT_VERSION"
    how_create = f"Create PLEM_COMPAT_VERSION holding the line {PROTOCOL_VERSION}"
    try:
        raw = read_regular(path, MAX_COMPAT_BYTES)
    except FileRefused as exc:
        if exc.limit is not None:
            return [finding(
                "PLEM107", "PLEM_COMPAT_VERSION is too large to hold a version",
                what=f"One line, MAJOR.MINOR.PATCH, e.g. 1.0.0 (at most "
                     f"{size_text(MAX_COMPAT_BYTES)})", why=f"PLEM_COMPAT_VERSION: {exc.why}",
                how=how_create, file="PLEM_COMPAT_VERSION")]
        return [finding(
            "PLEM004", "PLEM_COMPAT_VERSION is not a regular file",
            what="A PLEM_COMPAT_VERSION file: a regular file holding one version line",
            why=f"PLEM_COMPAT_VERSION: {exc.why}",
            how=f"Replace it with a regular file holding the line {PROTOCOL_VERSION}",
            file="PLEM_COMPAT_VERSION")]
    except FileNotFoundError:
        return [finding(
            "PLEM106", f"No PLEM_COMPAT_VERSION in package '{pkg.name}'",
            what="A PLEM_COMPAT_VERSION file with the protocol version the package targets",
            why="The file does not exist", how=how_create, file="PLEM_COMPAT_VERSION")]
    except OSError as exc:
        return [finding(
            "PLEM004", "Cannot read PLEM_COMPAT_VERSION", what="A readable file",
            why=exc.strerror or str(exc), how="Fix its permissions",
            file="PLEM_COMPAT_VERSION")]
    try:
        text = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        text = repr(raw[:20])
    try:
        parse_semver(text)
    except ValueError:
        return [finding(
            "PLEM107", "PLEM_COMPAT_VERSION is not a SemVer version",
            what="MAJOR.MINOR.PATCH, e.g. 1.0.0", why=f"Found {text[:40]!r}", how=how_create,
            file="PLEM_COMPAT_VERSION", line=1)]
    files.compat_version = text
    if not is_compatible(text):
        return [finding(
            "PLEM108", f"Package '{pkg.name}' targets protocol {text}, which this runtime "
                       "does not implement",
            what=f"Same MAJOR and a MINOR no newer than this runtime's protocol "
                 f"{PROTOCOL_VERSION}", why=f"PLEM_COMPAT_VERSION is {text}",
            how=f"Upgrade plem-runtime, or, if the package does not need newer features, set "
                f"PLEM_COMPAT_VERSION to {PROTOCOL_VERSION}", file="PLEM_COMPAT_VERSION", line=1)]
    return []




def _wrapper_advice(pkg: Package, path: Path, shown: str) -> str:
    """PLEM101's HOW for a top-level xacro found outside urdf/: only what the file supports.
    A file that defines a macro is included and the macro called; a file that defines none is
    included after the wrapper declares the arguments it reads (xacro keeps an argument's
    first declaration, so the wrapper's values win)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        root = None
    macros, args = [], []
    for ns in XACRO_NAMESPACES:
        if root is not None:
            macros += [el.get("name", "") for el in root.iter(f"{{{ns}}}macro")]
            args += [(el.get("name", ""), el.get("default")) for el in root.iter(f"{{{ns}}}arg")]
    include = f'<xacro:include filename="$(find {pkg.name})/{shown}"/>'
    if macros:
        return (f"Create urdf/<name>.urdf.xacro as an argument-free wrapper that includes "
                f"{shown} and calls its macro '{macros[0]}' with every argument set:\n"
                f"        {include}\n        <xacro:{macros[0]} .../>\n"
                "      or use urdf_file:=/path launch argument")
    shown_args = "\n".join(
        f'        <xacro:arg name="{n}" default="{d if d is not None else "..."}"/>'
        for n, d in args[:6])
    more = f"\n        <!-- and {', '.join(n for n, _ in args[6:])} -->" if len(args) > 6 else ""
    return (f"Create urdf/<name>.urdf.xacro as an argument-free wrapper. {shown} defines no "
            "macro to call: declare the arguments it reads first, with your values (xacro "
            "keeps an argument's first declaration), then include it:\n"
            + (shown_args + more + "\n" if args else "")
            + f"        {include}\n      or use urdf_file:=/path launch argument")


#: xacro elements that only define things; a file with nothing else builds no robot itself.
_DEFINITIONS = {"macro", "include", "property", "arg", "if", "unless"}


def _is_top_level(path: Path) -> bool:
    """Whether a xacro builds a robot (links, joints or macro calls at the top level), rather
    than only defining macros for others to call."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return False
    for child in root:
        if not isinstance(child.tag, str):
            continue
        ns, _, local = child.tag.rpartition("}")
        if ns.lstrip("{") in XACRO_NAMESPACES and local in _DEFINITIONS:
            continue
        return True
    return False
