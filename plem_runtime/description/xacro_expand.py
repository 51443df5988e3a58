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

Every package is an attacker's input, and xacro (2.1.1) bounds nothing: a 50 MB include never
finished (inserting a body's nodes one by one is quadratic), an alias bomb through
``xacro.load_yaml`` took 2.5 GB, an included FIFO blocked the open for ever. :class:`Limits`
bounds one expansion, from hooks installed (under the lock) on what xacro opens, loads,
evaluates and inserts (:class:`_Bounds`): regular files only, a size cap on every file read, a
budget of bytes, elements, evaluated text and seconds for the whole expansion, and YAML aliases
counted as they expand. Going over any of them is a :class:`XacroError` (PLEM201, or PLEM004
for a file that is not a regular file) that names the file and the limit. What no hook can
bound: a single ``${...}`` expression that computes for long or builds one huge value
(``${10**10**8}``) runs until it ends, as in xacro itself.
"""

from __future__ import annotations

import contextlib
import contextvars
import io
import os
import re
import threading
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from plem_runtime.errors import DescriptionError, PackageNotFoundError
from plem_runtime.description.bounded_read import FileRefused, read_regular, size_text
from plem_runtime.description.package_path import Package, PackagePath, read_package_name

_LOCK = threading.Lock()
XACRO_NAMESPACES = ("http://www.ros.org/wiki/xacro", "http://wiki.ros.org/xacro",
             "http://ros.org/wiki/xacro")
_ARG_RE = re.compile(r"\$\(arg\s+([^\s)]+)\s*\)")

#: The file size above which a xacro input is refused (a description is a few hundred kB).
MAX_INPUT_BYTES = 8 * 1024 * 1024


@dataclass(frozen=True)
class Limits:
    """The bounds of one expansion. The defaults are far above any real description (a
    robot arm expands to a few hundred elements from well under 1 MiB of files) and are
    documented in the README ("Limits of a description")."""

    #: Bytes of any one xacro or URDF file: the top file and every include.
    file_bytes: int = MAX_INPUT_BYTES
    #: Bytes of any one YAML file read through ``xacro.load_yaml``.
    yaml_bytes: int = 1024 * 1024
    #: Nodes of one YAML document once its aliases are expanded (an alias bomb).
    yaml_nodes: int = 100_000
    #: Bytes of every file read in one expansion together (an include read again and again).
    total_bytes: int = 16 * 1024 * 1024
    #: XML elements evaluated in one expansion (the expanded URDF's size, and memory).
    elements: int = 50_000
    #: Characters of evaluated text (attributes, text, expressions) in one expansion.
    text_chars: int = 32 * 1024 * 1024
    #: Wall-clock seconds of one expansion.
    seconds: float = 30.0


DEFAULT_LIMITS = Limits()


class _OverBudget(Exception):
    """One of the :class:`Limits` was passed: ``title``/``why``/``how`` for the error, and the
    file being read when it happened (None: the file xacro was reading)."""

    def __init__(self, title: str, why: str, how: str, file: str | None = None) -> None:
        super().__init__(why)
        self.title, self.why, self.how, self.file = title, why, how, file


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
    #: Every ``$(find name)``: the package it resolved to, by name.
    packages: dict[str, Package] = field(default_factory=dict)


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


class _Bounds:
    """Holds one expansion to its :class:`Limits`, from inside xacro: installed around one
    ``process_file`` under the lock, it replaces xacro's ``open`` (regular files only, each
    under its cap), its ``xacro.load_yaml`` (the same, and aliases counted as they expand),
    and wraps ``eval_all`` (elements) and ``eval_text`` (characters). It redoes
    ``replace_node`` and ``remove_previous_comments`` in linear time: xacro's insert a body's
    nodes one at a time, each a search of the parent's children, which made a 50 MB include
    or a flat macro of 10^5 elements run for minutes. Each hook checks the clock. Once a limit is passed, every later hook
    raises again, so xacro cannot swallow it."""

    def __init__(self, xacro, limits: Limits) -> None:
        self.xacro = xacro
        self.limits = limits
        self.deadline = time.monotonic() + limits.seconds
        self.bytes = self.elements = self.chars = 0
        self.over: _OverBudget | None = None
        self._hints: dict[int, int] = {}

    # the checks ---------------------------------------------------------------------------
    def _raise(self, over: _OverBudget):
        self.over = over
        raise over

    def check(self) -> None:
        if self.over is not None:
            raise self.over
        if time.monotonic() > self.deadline:
            self._raise(_OverBudget(
                "xacro took too long to expand",
                f"The expansion ran past its time limit of {self.limits.seconds:g} s",
                "A description expands in well under a second: look for a macro that calls "
                "itself many times, or an include inside a macro called in a loop"))

    def read(self, name: str, limit: int, what: str) -> bytes:
        """The bytes of a file xacro reads (``what``: "xacro file", "YAML file")."""
        self.check()
        try:
            data = read_regular(Path(name), limit)
        except FileRefused as exc:
            exc.what = what
            raise
        self.bytes += len(data)
        if self.bytes > self.limits.total_bytes:
            self._raise(_OverBudget(
                "xacro read too much to expand",
                f"The files read in this expansion passed {size_text(self.limits.total_bytes)} "
                f"together (at {name})",
                "Include each file once, outside any macro that is called many times",
                file=name))
        return data

    # the hooks -----------------------------------------------------------------------------
    def _open(self, name, *_):
        # xacro opens files only to read them (parse; load_yaml is replaced): every one is a
        # bounded read, and expat decodes the bytes as the XML declaration says
        return io.BytesIO(self.read(str(name), self.limits.file_bytes, "xacro file"))

    def _load_yaml(self, filename):
        x = self.xacro
        filename = x.abs_filename_spec(filename)
        full = os.path.join(x.root_dir, filename)
        data = self.read(full, self.limits.yaml_bytes, "YAML file")
        x.filestack.append(filename)
        try:
            return x.YamlListWrapper.wrap(self._yaml(data, full))
        finally:
            x.filestack.pop()
            x.all_includes.append(filename)

    def _yaml(self, data: bytes, name: str):
        import yaml

        class Loader(yaml.SafeLoader):
            pass

        for unit in self.xacro.ConstructUnits:
            Loader.add_constructor(unit.value.tag, unit.constructor)
        loader = Loader(data)
        try:
            node = loader.get_single_node()
            if node is None:
                return None
            self._count_yaml(node, name)
            return loader.construct_document(node)
        except RecursionError:
            self._raise(_OverBudget(
                "A YAML file is nested too deep to load", f"{name} nests too deep",
                "Flatten the YAML: a configuration is a few levels deep", file=name))
        finally:
            loader.dispose()

    def _count_yaml(self, root, name: str) -> None:
        """Refuse a document whose nodes, with every alias expanded, pass the limit, or
        whose alias refers to itself. Each distinct node is visited once."""
        import yaml

        limit = self.limits.yaml_nodes
        sizes: dict[int, int] = {}
        open_nodes: set[int] = set()
        stack = [(root, False)]
        while stack:
            node, done = stack.pop()
            if isinstance(node, yaml.MappingNode):
                kids = [n for pair in node.value for n in pair]
            elif isinstance(node, yaml.SequenceNode):
                kids = list(node.value)
            else:
                kids = []
            if done:
                open_nodes.discard(id(node))
                sizes[id(node)] = 1 + sum(sizes[id(k)] for k in kids)
                if sizes[id(node)] > limit:
                    self._raise(_OverBudget(
                        "A YAML file expands past the node limit",
                        f"{name}: with its aliases (*name) expanded, the document has more "
                        f"than {limit} nodes (an alias bomb?)",
                        "Write the values out, or use fewer nested aliases", file=name))
                continue
            if id(node) in sizes:
                continue
            open_nodes.add(id(node))
            stack.append((node, True))
            for kid in kids:
                if id(kid) in open_nodes:
                    self._raise(_OverBudget(
                        "A YAML alias refers to itself",
                        f"{name}: an alias (*name) is used inside the node it names, a "
                        "structure without end", "Remove the self-reference", file=name))
                if id(kid) not in sizes:
                    stack.append((kid, False))

    def _eval_all(self, node, macros, symbols):
        self.elements += 1
        if self.elements > self.limits.elements:
            self._raise(_OverBudget(
                "The expanded description has too many elements",
                f"The expansion passed {self.limits.elements} XML elements",
                "A robot description has hundreds to a few thousand elements: look for a "
                "macro that calls itself, or a generated file that does not belong here"))
        self.check()
        return self._saved["eval_all"](node, macros, symbols)

    def _eval_text(self, text, symbols):
        result = self._saved["eval_text"](text, symbols)
        # a container becomes text too (str() of it, in an attribute): its length is a
        # lower bound of that text
        if isinstance(result, (str, list, tuple, dict, set, frozenset)):
            self.chars += len(result)
            if self.chars > self.limits.text_chars:
                self._raise(_OverBudget(
                    "The expanded description has too much text",
                    f"The evaluated attributes and text passed {self.limits.text_chars} "
                    "characters", "Look for a property that builds a long string, used in a "
                    "macro that is called many times"))
        self.check()
        return result

    # linear tree edits ------------------------------------------------------------------
    def _index(self, parent, node) -> int:
        """Where ``node`` is among ``parent``'s children: near the last edit of ``parent``
        first (xacro edits a parent's children left to right), else a search."""
        siblings = parent.childNodes
        hint = self._hints.get(id(parent), 0)
        for i in range(max(hint - 2, 0), min(hint + 3, len(siblings))):
            if siblings[i] is node:
                return i
        return siblings.index(node)

    def _splice(self, parent, at: int, remove: int, new: list) -> None:
        """Replace ``remove`` children of ``parent`` from ``at`` by ``new`` (already detached
        from any other parent), keeping minidom's sibling links."""
        from xml.dom import minidom

        siblings = parent.childNodes
        for gone in siblings[at:at + remove]:
            gone.parentNode = gone.previousSibling = gone.nextSibling = None
        siblings[at:at + remove] = new
        before = siblings[at - 1] if at > 0 else None
        for child in new:
            child.parentNode = parent
            child.previousSibling = before
            if before is not None:
                before.nextSibling = child
            before = child
        after = siblings[at + len(new)] if at + len(new) < len(siblings) else None
        if before is not None:
            before.nextSibling = after
        if after is not None:
            after.previousSibling = before
        self._hints[id(parent)] = at + len(new)
        minidom._clear_id_cache(parent)

    def _detach(self, node) -> None:
        if node.parentNode is not None:
            self._splice(node.parentNode, self._index(node.parentNode, node), 1, [])

    def _replace_node(self, node, by, content_only=False):
        """xacro's replace_node (xmlutils), linear in the nodes moved."""
        self.check()
        new = []
        for doc in ([] if by is None else by if isinstance(by, list) else [by]):
            if content_only:
                moved = list(doc.childNodes)
                if doc is not node:
                    self._splice(doc, 0, len(moved), [])
                else:
                    del doc.childNodes[:]
                new.extend(moved)
            else:
                self._detach(doc)
                new.append(doc)
        parent = node.parentNode
        self._splice(parent, self._index(parent, node), 1, new)

    def _remove_previous_comments(self, node):
        """xacro's remove_previous_comments, with the same result, on linear edits."""
        from xml.dom import Node

        empty = self.xacro._empty_text_node
        following = node.nextSibling
        previous = node.previousSibling
        while previous:
            if previous.nodeType == Node.TEXT_NODE and previous.data.isspace() and \
                    previous.data.count("\n") <= 1:
                previous = previous.previousSibling  # skip one empty text node
            if previous and previous.nodeType == Node.COMMENT_NODE:
                comment, previous = previous, previous.previousSibling
                self._detach(comment)
            else:
                # xacro moves one empty text node here, to stop later calls removing comments
                if following is not None and following is not empty:
                    self._detach(empty)
                    parent = following.parentNode
                    self._splice(parent, self._index(parent, following), 0, [empty])
                return

    def __enter__(self) -> "_Bounds":
        x = self.xacro
        self._saved = {name: getattr(x, name) for name in (
            "eval_all", "eval_text", "replace_node", "remove_previous_comments")}
        namespace = x._global_symbols["xacro"]
        self._saved_yaml = (namespace["load_yaml"], x._global_symbols.get("load_yaml"))
        x.open = self._open
        x.eval_all, x.eval_text, x.replace_node = \
            self._eval_all, self._eval_text, self._replace_node
        x.remove_previous_comments = self._remove_previous_comments
        namespace["load_yaml"] = self._load_yaml

        def deprecated_load_yaml(*args, **kwargs):
            x.warning("Using load_yaml() directly is deprecated. Use xacro.load_yaml() instead.")
            return self._load_yaml(*args, **kwargs)

        if self._saved_yaml[1] is not None:
            x._global_symbols["load_yaml"] = deprecated_load_yaml
        return self

    def __exit__(self, *exc) -> None:
        x = self.xacro
        del x.open
        for name, saved in self._saved.items():
            setattr(x, name, saved)
        x._global_symbols["xacro"]["load_yaml"] = self._saved_yaml[0]
        if self._saved_yaml[1] is not None:
            x._global_symbols["load_yaml"] = self._saved_yaml[1]


def _root_arg_uses(path: Path) -> tuple[set[str], dict[str, str | None]]:
    """($(arg) names used in the root element's attributes, {declared arg: its default})."""
    try:
        root = ET.fromstring(read_regular(path, MAX_INPUT_BYTES))
    except (OSError, ET.ParseError, FileRefused):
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
                lines = read_regular(candidate, MAX_INPUT_BYTES).decode(
                    errors="replace").splitlines()
            except (OSError, FileRefused):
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


#: The recorders of :func:`recording` in force (innermost last).
_READS: contextvars.ContextVar[tuple[list, ...]] = contextvars.ContextVar("xacro_reads",
                                                                          default=())


@contextlib.contextmanager
def recording():
    """Within it, every :func:`expand` appends (the top file, every file xacro opened, the
    ``$(find)`` resolutions by name) to the list it yields: what a cache of the expanded
    description must check (plem_runtime.description.description_cache)."""
    seen: list = []
    token = _READS.set((*_READS.get(), seen))
    try:
        yield seen
    finally:
        _READS.reset(token)


def expand(path: Path, package_path: PackagePath, mappings: Mapping[str, object] | None = None,
           *, display_name: str | None = None, limits: Limits = DEFAULT_LIMITS) -> Expansion:
    """Expand ``path`` and return the XML text.

    ``mappings`` are xacro arguments (``prefix`` -> ``"left_"``); values are converted to str.
    ``limits`` bound the expansion (see :class:`Limits`).
    Raises :class:`XacroError` with a WHAT/WHY/HOW text on any failure.
    """
    file_rel = display_name or str(path)
    path = path.absolute()
    _check_readable(path, file_rel, limits)
    args = {str(k): str(v) for k, v in (mappings or {}).items()}
    finder = _Finder(package_path)
    run = _process(path, args, limits, finder)
    for seen in _READS.get():  # description_cache: every file and package this expansion used
        seen.append((path, run.includes, {n: p.path for n, p in finder.found.items()}))
    if run.error is None:
        return Expansion(run.text, run.includes, run.warnings, run.trace.macros,
                         run.trace.ros2_control, finder.found)
    error = run.error
    for exc in _exception_chain(error):
        if isinstance(exc, FileRefused):
            raise _refused(exc, path, file_rel) from None
        if isinstance(exc, _OverBudget):
            raise _over_budget(exc, path, file_rel, run.where) from None
    if isinstance(error, RecursionError) or any(isinstance(e, RecursionError)
                                                for e in _exception_chain(error)):
        raise _too_deep(path, file_rel, run.files, run.macros) from None
    raise _translate(error, path, file_rel, run.where, finder.missing) from None


def _check_readable(path: Path, file_rel: str, limits: Limits) -> None:
    """The top xacro file is a regular file under its cap (PLEM201) and readable
    (PLEM004), before xacro is given it."""
    try:
        read_regular(path, limits.file_bytes)
    except FileRefused as exc:
        exc.what = "xacro file"
        raise _refused(exc, path, file_rel) from None
    except OSError as exc:
        raise XacroError(
            f"Cannot read {file_rel}",
            what="A readable xacro file", why=f"{type(exc).__name__}: {exc.strerror or exc}",
            how="Check that the file exists and is readable (permissions, broken symlink)",
            file=file_rel, code="PLEM004",
        ) from None


class _Finder:
    """xacro's ``$(find pkg)`` through the package path, noting the packages it found
    (by name) and the names it did not find."""

    def __init__(self, package_path: PackagePath) -> None:
        self.package_path = package_path
        self.missing: list[str] = []
        self.found: dict[str, Package] = {}

    def __call__(self, pkg: str) -> str:
        try:
            found = self.package_path.find(pkg)
        except PackageNotFoundError:
            self.missing.append(pkg)
            raise
        self.found.setdefault(pkg, found)
        return str(found.path)


@dataclass
class _Run:
    """One run of xacro: its output, or the error and where in the sources it was."""

    trace: _Trace
    text: str = ""
    includes: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    error: BaseException | None = None
    #: innermost last: the files being read, then the files whose macro bodies were being
    #: expanded (a macro's body is in the file that defined it)
    where: list[str] = field(default_factory=list)
    macros: list[str] = field(default_factory=list)  # the macro stack at the error
    files: list[str] = field(default_factory=list)  # the file stack at the error


def _process(path: Path, args: dict[str, str], limits: Limits, finder: _Finder) -> _Run:
    """Run xacro on ``path`` under the lock, with ``$(find)`` through ``finder``, the
    expansion bounded and traced, and xacro's module state put back afterwards."""
    import xacro
    import xacro.substitution_args as subst

    stderr = io.StringIO()
    with _LOCK:
        saved_find, saved_dict_find = subst._eval_find, subst._eval_dict.get("find")
        subst._eval_find = finder
        subst._eval_dict["find"] = finder
        xacro.all_includes = []
        xacro.substitution_args_context.clear()
        xacro.substitution_args_context["filename"] = str(path)
        xacro.verbosity = 0
        run = _Run(trace=_Trace(xacro))
        bounds = _Bounds(xacro, limits)
        try:
            with contextlib.redirect_stderr(stderr), run.trace, bounds:
                doc = xacro.process_file(str(path), mappings=args)
                bounds.check()  # a limit passed inside a call that xacro swallowed
                run.text = doc.toprettyxml(indent="  ")
            run.includes = [Path(p).resolve() for p in xacro.all_includes]
        except Exception as exc:  # xacro raises anything from eval(); all are user errors
            run.files = [f for f in (xacro.filestack or []) if f]
            run.where = run.files + [m.history[-1][-1] for m in (xacro.macrostack or [])
                                     if m.history and m.history[-1] and m.history[-1][-1]]
            run.macros = [m.body.getAttribute("name") for m in (xacro.macrostack or [])]
            run.error = exc
        finally:
            subst._eval_find = saved_find
            if saved_dict_find is not None:
                subst._eval_dict["find"] = saved_dict_find
            xacro.substitution_args_context.clear()
            xacro.all_includes = []
    run.warnings = [ln for ln in stderr.getvalue().splitlines() if ln.strip()]
    return run


def _refused(exc: FileRefused, path: Path, file_rel: str) -> XacroError:
    """A file xacro was to read that is not a regular file, or is over its cap."""
    shown = _named(exc.path, path, file_rel)
    if exc.limit is not None:
        return XacroError(
            f"{shown} is too large to be part of a robot description",
            what=f"Each {exc.what} of a description under {size_text(exc.limit)}",
            why=f"{shown}: {exc.why}",
            how="Point the include (or xacro.load_yaml) at the right file; a description "
                "is a few hundred kB",
            file=shown, code="PLEM201")
    return XacroError(
        f"{shown} is not a regular file",
        what=f"Every {exc.what} a description reads is a regular file",
        why=f"{shown}: {exc.why}",
        how="Point the include (or xacro.load_yaml) at a regular file; a FIFO, a device or "
            "a folder is never part of a description",
        file=shown, code="PLEM004")


def _named(file, path: Path, file_rel: str) -> str:
    """A file for a message: as the caller shows the top file, else package-relative."""
    if Path(file).absolute() == path:
        return file_rel
    return package_relative(Path(file).absolute(), _own_root(path))


def _over_budget(exc: _OverBudget, path: Path, file_rel: str, stack: list) -> XacroError:
    """A limit of :class:`Limits` passed: the file it happened in, and the limit."""
    file = exc.file or next((str(f) for f in reversed(stack) if f), str(path))
    shown = _named(file, path, file_rel)
    why = exc.why.replace(exc.file, shown) if exc.file else exc.why
    return XacroError(
        f"{exc.title} ({shown})",
        what="A xacro expansion within the limits of a description (see the README, "
             "\"Limits of a description\")",
        why=why, how=exc.how, file=shown, code="PLEM201")


def _too_deep(path: Path, file_rel: str, files: list, macros: list[str]) -> XacroError:
    """Python's recursion limit, reached by an include cycle (named: a.xacro -> b.xacro ->
    a.xacro) or by a macro that calls itself (named, with the file)."""
    chain = [Path(f).absolute() for f in files]
    seen: dict[Path, int] = {}
    for i, f in enumerate(chain):
        if f in seen:
            names = [_named(p, path, file_rel) for p in chain[:i + 1]]
            cycle = " -> ".join(names)
            return XacroError(
                f"{file_rel} includes itself through a cycle: {cycle}",
                what="Includes that form a tree: no file includes a file that (through its "
                     "own includes) includes it back",
                why=f"The include chain {cycle} comes back to {names[seen[f]]}",
                how=(f"Remove the <xacro:include> of {names[-1]} from itself" if len(names) == 2
                     else f"Remove the <xacro:include> of {names[-1]} from {names[-2]} (files "
                          "whose macros use each other's are both included by the top file)"),
                file=names[-2], code="PLEM201")
        seen[f] = i
    named = next((m for i, m in enumerate(macros) if m in macros[:i]), None)
    where = _named(chain[-1], path, file_rel) if chain else file_rel
    if named:
        why = f"The macro '{named}' calls itself, over and over (in {where})"
        how = (f"Give the recursion of '{named}' an end: a <xacro:if> that stops it, on a "
               "parameter that changes at each call")
    else:
        why = f"Elements, macros or includes nest too deep to expand (in {where})"
        how = "Run `xacro <file>` to see the failing macro, then fix the file"
    return XacroError(f"xacro failed on {file_rel}: recursion too deep",
                      what="A xacro file that expands without arguments", why=why, how=how,
                      file=where, code="PLEM201")


def line_of(path: Path, needles, *, every: bool = False) -> int | None:
    """The first line of ``path`` holding one of ``needles`` (with ``every``: all of them)
    outside an XML comment; None when there is none or the file cannot be read."""
    try:
        text = read_regular(path, MAX_INPUT_BYTES).decode(errors="replace")
    except (OSError, FileRefused):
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
    return XacroError(
        f"xacro failed on {file_rel}",
        what="A xacro file that expands without arguments",
        why=message[:600],
        how="Run `xacro <file>` to see the failing macro, then fix the file",
        file=where, line=line, code="PLEM201",
    )
