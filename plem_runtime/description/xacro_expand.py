"""Expand a xacro file in process, with ``$(find pkg)`` resolved through the package path.

The PyPI ``xacro`` (2.1.x) resolves ``$(find)`` with ``ament_index_python``, which needs a ROS
install prefix. Here :func:`expand` points it at :class:`~plem_runtime.description.package_path.PackagePath`
instead. The traps measured in xacro 2.1.1, and what this module does about each:

- ``xacro.process()`` raises SystemExit and leaves ``sys.stdout`` replaced: we call
  ``process_file`` and catch its exceptions.
- every mapping value must be a string: :func:`expand` converts them.
- ``$(arg x)`` in the root element's attributes fails even when ``x`` is declared, because the
  root's attributes are evaluated before its ``<xacro:arg>`` children: the error says so.
- ``$(dirname)`` needs ``substitution_args_context['filename']``: set to the file.
- relative includes resolve against a module-level file stack: ``process_file`` calls
  ``init_stacks`` for us.
- the module-level state is not thread-safe: one lock serialises every expansion.

xacro writes its warnings to stderr; they are captured and returned, never mixed into output.
"""

from __future__ import annotations

import contextlib
import io
import re
import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from plem_runtime.errors import DescriptionError, PackageNotFoundError
from plem_runtime.description.package_path import PackagePath, read_package_name

_LOCK = threading.Lock()
XACRO_NAMESPACES = ("http://www.ros.org/wiki/xacro", "http://wiki.ros.org/xacro",
             "http://ros.org/wiki/xacro")
_ARG_RE = re.compile(r"\$\(arg\s+([^\s)]+)\s*\)")

#: The file size above which a xacro input is refused (a description is a few hundred kB).
MAX_INPUT_BYTES = 8 * 1024 * 1024


class XacroError(DescriptionError):
    """xacro could not expand a file. ``missing_arg`` names an argument the file needs."""

    def __init__(self, title: str, *, missing_arg: str | None = None, **kw) -> None:
        super().__init__(title, **kw)
        self.missing_arg = missing_arg


@dataclass(frozen=True)
class MacroDefinition:
    """One ``<xacro:macro name=...>`` that xacro read, and where."""

    name: str
    file: Path
    #: The macros being expanded when it was read (innermost last): a definition read inside
    #: a macro body (an include there) is local to each call of that macro and shadows any
    #: definition of the same name outside it.
    inside: tuple[str, ...] = ()


@dataclass
class Expansion:
    """The expanded XML and what went into it."""

    xml: str
    #: Every file xacro opened (includes and load_yaml), resolved.
    includes: list[Path] = field(default_factory=list)
    #: xacro's own warnings (deprecations, redefinitions), one per line.
    warnings: list[str] = field(default_factory=list)
    #: Every macro definition xacro read, by name, in reading order.
    macros: dict[str, list[MacroDefinition]] = field(default_factory=dict)
    #: The macro calls whose body holds a <ros2_control> element: (name, the definition used).
    ros2_control_macros: list[tuple[str, Path]] = field(default_factory=list)


class _Trace:
    """Records what xacro did that its output does not show: which macro definitions it read
    (and inside which macro body), and which definition each <ros2_control>-emitting call
    used. Installed around one ``process_file`` under the lock, by wrapping xacro's
    ``grab_macro`` and ``resolve_macro``."""

    def __init__(self, xacro) -> None:
        self.xacro = xacro
        self.macros: dict[str, list[MacroDefinition]] = {}
        self.ros2_control: list[tuple[str, Path]] = []

    def __enter__(self) -> "_Trace":
        x = self.xacro
        self._grab, self._resolve = x.grab_macro, x.resolve_macro

        def grab_macro(elt, macros):
            stack = [f for f in (x.filestack or []) if f]
            inside = tuple(m.body.getAttribute("name") for m in (x.macrostack or []))
            name = elt.getAttribute("name")
            if stack:
                self.macros.setdefault(name, []).append(
                    MacroDefinition(name, Path(stack[-1]).resolve(), inside))
            return self._grab(elt, macros)

        def resolve_macro(fullname, macros, symbols):
            found = self._resolve(fullname, macros, symbols)
            macro = found[2]
            history = [f for f in (macro.history[-1] if macro.history else []) if f]
            if history and macro.body.getElementsByTagName("ros2_control"):
                self.ros2_control.append((fullname, Path(history[-1]).resolve()))
            return found

        x.grab_macro, x.resolve_macro = grab_macro, resolve_macro
        return self

    def __exit__(self, *exc) -> None:
        self.xacro.grab_macro, self.xacro.resolve_macro = self._grab, self._resolve


def _root_arg_uses(path: Path) -> tuple[set[str], dict[str, str | None]]:
    """($(arg) names used in the root element's attributes, {declared arg: its default})."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return set(), {}
    used = {m for v in root.attrib.values() for m in _ARG_RE.findall(v)}
    declared = {
        el.get("name", ""): el.get("default")
        for ns in XACRO_NAMESPACES for el in root.iter(f"{{{ns}}}arg")
    }
    return used, declared


def root_arg_default(path: Path, name: str) -> str | None:
    """The literal default of ``name`` when the file uses $(arg name) in its root element's
    attributes and declares it (the xacro trap above); None otherwise. Callers use it to
    expand such a file anyway and report everything else it lacks."""
    used, declared = _root_arg_uses(path)
    default = declared.get(name)
    if name in used and default is not None and "$(" not in default:
        return default
    return None


def _exception_chain(exc: BaseException):
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        yield exc
        exc = getattr(exc, "exc", None) or exc.__cause__ or exc.__context__


def _declared_later(name: str, stack: list, used_at: str) -> tuple[Path, int, str] | None:
    """A ``<xacro:arg name=...>`` declaration of ``name`` in the packages of the files xacro
    was reading, which it had not reached when the argument was used: (file, line, default)."""
    roots = []
    for f in stack:
        for parent in Path(f).parents:
            if (parent / "package.xml").is_file():
                roots.append(parent)
                break
    needle = re.compile(rf"<xacro:arg\s+name=[\"']{re.escape(name)}[\"']"
                        rf"(?:\s+default=[\"']([^\"']*)[\"'])?")
    for root in dict.fromkeys(roots):
        for seen, candidate in enumerate(sorted(root.rglob("*.xacro"))):
            if seen > 500:
                break
            try:
                lines = candidate.read_text(errors="replace").splitlines()
            except OSError:
                continue
            for number, text in enumerate(lines, 1):
                found = needle.search(text)
                if found:
                    return candidate, number, found.group(1) or ""
    return None


def package_relative(file: Path, own_root: Path | None) -> str:
    """``file`` for a message: relative to ``own_root`` (the package being checked) when
    inside it, ``<package>/<path>`` when inside another package, else as it is."""
    file = Path(file)
    if own_root is not None:
        try:
            return str(file.relative_to(own_root))
        except ValueError:
            pass
    for parent in file.parents:
        if (parent / "package.xml").is_file():
            name = read_package_name(parent / "package.xml") or parent.name
            return f"{name}/{file.relative_to(parent)}"
    return str(file)


def _own_root(top: Path) -> Path | None:
    return next((p for p in top.absolute().parents if (p / "package.xml").is_file()), None)


def _needs_arg_error(path: Path, name: str, file_rel: str, where: str | None = None,
                     line: int | None = None, stack: list = ()) -> XacroError:
    used_in_root, declared = _root_arg_uses(path)
    at = f"{where}:{line}" if where and line else (where or file_rel)
    later = None if name in used_in_root and name in declared else \
        _declared_later(name, stack, at)
    if name in used_in_root and name in declared:
        why = (f"$(arg {name}) is used in the attributes of the root <robot> element; xacro "
               f"evaluates those before the <xacro:arg name=\"{name}\"> declaration, so its "
               "default never applies and the file only works with "
               f"{name}:=... on the command line")
    elif later is not None:
        decl, decl_line, default = later
        decl = package_relative(decl, _own_root(path))
        why = (f"$(arg {name}) is used at {at} before xacro reads its declaration "
               f"<xacro:arg name=\"{name}\" default=\"{default}\"> at {decl}:{decl_line}: "
               "xacro reads declarations in document order, so a default declared after "
               "the first use (in a file included later) does not apply to it")
    else:
        why = (f"$(arg {name}) is used at {at}, and no value is given and no "
               f"<xacro:arg name=\"{name}\"> declaration came before it")
    how = None
    if later is not None:
        how = (f"Declare the argument before its first use, with the value you want: in a "
               f"wrapper urdf/*.urdf.xacro, put <xacro:arg name=\"{name}\" "
               f"default=\"{later[2] or '...'}\"/> above the include of {file_rel} (xacro "
               "keeps an argument's first declaration)")
    return XacroError(
        f"{file_rel} needs the argument '{name}'",
        what="xacro files must be independently executable without arguments "
             "(`xacro my_robot.urdf.xacro` works as it is)",
        why=why,
        how=how or ("Write a wrapper xacro that gives every argument a value, and make it the "
             "package's urdf/*.urdf.xacro, for example:\n"
             "        <robot name=\"my_robot\" xmlns:xacro=\"http://www.ros.org/wiki/xacro\">\n"
             "          <xacro:include filename=\"base_robot.urdf.xacro\"/>\n"
             f"          <xacro:base_robot {name}=\"...\" prefix=\"\"/>\n"
             "        </robot>\n"
             "      (and use a literal robot name, not $(arg ...), in <robot name=...>)"),
        file=where or file_rel, line=line, code="PLEM202", missing_arg=name,
    )


def expand(path: Path, package_path: PackagePath, mappings: Mapping[str, object] | None = None,
           *, display_name: str | None = None) -> Expansion:
    """Expand ``path`` and return the XML text.

    ``mappings`` are xacro arguments (``prefix`` -> ``"left_"``); values are converted to str.
    Raises :class:`XacroError` with a WHAT/WHY/HOW text on any failure.
    """

    import xacro
    import xacro.substitution_args as subst

    file_rel = display_name or str(path)
    path = path.absolute()
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise XacroError(
            f"Cannot read {file_rel}",
            what="A readable xacro file", why=f"{type(exc).__name__}: {exc.strerror or exc}",
            how="Check that the file exists and is readable (permissions, broken symlink)",
            file=file_rel, code="PLEM004",
        ) from None
    if size > MAX_INPUT_BYTES:
        raise XacroError(
            f"{file_rel} is too large to be a robot description",
            what=f"A xacro file under {MAX_INPUT_BYTES // (1024 * 1024)} MiB",
            why=f"The file is {size} bytes", how="Point the package at the right file",
            file=file_rel, code="PLEM201",
        )
    args = {str(k): str(v) for k, v in (mappings or {}).items()}
    missing_packages: list[str] = []

    def find(pkg: str) -> str:
        try:
            return package_path.find_path(pkg)
        except PackageNotFoundError:
            missing_packages.append(pkg)
            raise

    stderr = io.StringIO()
    with _LOCK:
        saved_find, saved_dict_find = subst._eval_find, subst._eval_dict.get("find")
        subst._eval_find = find
        subst._eval_dict["find"] = find
        xacro.all_includes = []
        xacro.substitution_args_context.clear()
        xacro.substitution_args_context["filename"] = str(path)
        xacro.verbosity = 0
        trace = _Trace(xacro)
        try:
            with contextlib.redirect_stderr(stderr), trace:
                doc = xacro.process_file(str(path), mappings=args)
                text = doc.toprettyxml(indent="  ")
            includes = [Path(p).resolve() for p in xacro.all_includes]
            where = None
        except Exception as exc:  # xacro raises anything from eval(); all are user errors
            # innermost last: the files being read, then the files whose macro bodies were
            # being expanded (a macro's body is in the file that defined it)
            where = [f for f in (xacro.filestack or []) if f]
            where += [m.history[-1][-1] for m in (xacro.macrostack or [])
                      if m.history and m.history[-1] and m.history[-1][-1]]
            error = exc
        else:
            error = None
        finally:
            subst._eval_find = saved_find
            if saved_dict_find is not None:
                subst._eval_dict["find"] = saved_dict_find
            xacro.substitution_args_context.clear()
            xacro.all_includes = []
    warnings = [ln for ln in stderr.getvalue().splitlines() if ln.strip()]
    if error is None:
        return Expansion(text, includes, warnings, trace.macros, trace.ros2_control)
    raise _translate(error, path, file_rel, where or [], missing_packages) from None


def line_of(path: Path, needles, *, every: bool = False) -> int | None:
    """The first line of ``path`` holding one of ``needles`` (with ``every``: all of them)
    outside an XML comment; None when there is none or the file cannot be read."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return None
    text = re.sub(r"<!--.*?-->", lambda c: "\n" * c.group(0).count("\n"), text,
                  flags=re.DOTALL)
    for number, line in enumerate(text.splitlines(), 1):
        if (all if every else any)(n in line for n in needles):
            return number
    return None


def _innermost(stack: list, needles: list[str], path: Path, file_rel: str
               ) -> tuple[str, int | None]:
    """The innermost file xacro reached that holds one of ``needles`` (the text that
    failed), and the line; else the innermost file, with no line."""
    candidates = list(dict.fromkeys(str(f) for f in reversed(stack) if f)) or [str(path)]
    for cand in candidates if needles else []:
        line = line_of(Path(cand), needles)
        if line:
            return _shown(cand, path, file_rel), line
    return _shown(candidates[0], path, file_rel), None


def _shown(file: str, path: Path, file_rel: str) -> str:
    return file_rel if Path(file).absolute() == path else file


def _needles(chain: list, missing_packages: list[str], missing: str | None) -> list[str]:
    """The source text each kind of failure comes from, to find its line."""
    import xacro.substitution_args as subst

    for exc in chain:
        if isinstance(exc, subst.ArgException) and exc.args:
            return [f"$(arg {exc.args[0]})"]
    if missing_packages:
        return [f"$(find {missing_packages[-1]})"]
    if missing:
        return [Path(str(missing).split(": ")[-1]).name]
    text = " ".join(str(e) for e in chain)
    for pattern in (r"unknown macro name: (\S+)", r"name '(\w+)' is not defined",
                    r"Undefined parameters \[(\w+)", r"Invalid parameter \"(\w+)\""):
        found = re.search(pattern, text)
        if found:
            return [found.group(1)]
    return []


def _translate(error: BaseException, path: Path, file_rel: str, stack: list,
               missing_packages: list[str]) -> XacroError:
    import xml.parsers.expat

    import xacro.substitution_args as subst

    chain = list(_exception_chain(error))
    files_on_stack = [f for f in stack if f]
    in_file = next((str(f) for f in reversed(files_on_stack)), file_rel)
    if Path(in_file).absolute() == path:
        in_file = file_rel
    missing_file = next((e.filename for e in chain
                         if isinstance(e, FileNotFoundError) and e.filename), None)
    where, line = _innermost(stack, _needles(chain, missing_packages, missing_file), path,
                             file_rel)
    for exc in chain:
        if isinstance(exc, subst.ArgException):
            return _needs_arg_error(path, str(exc.args[0]) if exc.args else "?", file_rel,
                                    where, line, stack)
    if missing_packages:
        pkg = missing_packages[-1]
        return XacroError(
            f"{file_rel} includes from package '{pkg}', which is not on the package path",
            what=f"$(find {pkg}) resolves through the package path",
            why=f"No package named '{pkg}' in PLEM_PACKAGE_PATH, AMENT_PREFIX_PATH, "
                "ROS_PACKAGE_PATH or the built-ins",
            how=f"Add the folder holding '{pkg}' (the vendor package) to PLEM_PACKAGE_PATH",
            file=where, line=line, code="PLEM201",
        )
    for exc in chain:
        if isinstance(exc, xml.parsers.expat.ExpatError):
            return XacroError(
                f"{Path(in_file).name} is not valid XML",
                what="A well-formed XML (xacro) file",
                why=f"XML parse error: {xml.parsers.expat.ErrorString(exc.code)} "
                    f"at line {exc.lineno}, column {exc.offset}",
                how="Fix the XML at that line (an unclosed tag, a stray '&' or '<', "
                    "a missing quote)",
                file=in_file, line=exc.lineno, code="PLEM203",
            )
    missing = next((e.filename for e in chain
                    if isinstance(e, FileNotFoundError) and e.filename), None)
    if missing is None:
        missing = next((" ".join(str(e).split()) for e in chain if "No such file" in str(e)),
                       None)
    if missing is not None:
        how = ("Fix the include path. A $(find pkg)/... path points into the package's "
               "source folder here; a package whose install layout differs from its "
               "source layout needs a wrapper package")
        _, declared = _root_arg_uses(path)
        for arg, default in declared.items():
            if default and "$(" not in default and len(default) > 1 and \
                    re.search(rf"[/\\]{re.escape(default)}([/\\.]|$)", str(missing)):
                how = (f"The default of the argument '{arg}' ({default!r}) selects this file: "
                       f"write a wrapper xacro that sets {arg} to a real value")
                break
        return XacroError(
            f"{file_rel} includes a file that does not exist",
            what="Every <xacro:include> and xacro.load_yaml() file exists",
            why=f"Not found: {missing}", how=how, file=where, line=line, code="PLEM201",
        )
    message = " ".join(str(error).split()) or type(error).__name__
    if isinstance(error, RecursionError):
        message = "macro recursion too deep (a macro that calls itself?)"
    return XacroError(
        f"xacro failed on {file_rel}",
        what="A xacro file that expands without arguments",
        why=message[:600],
        how="Run `xacro <file>` to see the failing macro, then fix the file",
        file=where, line=line, code="PLEM201",
    )
