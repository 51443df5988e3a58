"""The SRDF: MoveIt's semantic description, the parts MoveIt users write.

Groups (chains, joints, links, subgroups), ``group_state``, ``end_effector``,
``virtual_joint``, ``disable_collisions`` and ``passive_joint``. Unknown elements are kept in
:attr:`Srdf.unknown` and reported as a warning (PLEM505), never as an error.
"""

from __future__ import annotations

import msgspec

from plem_runtime.description.findings import Finding, finding
from plem_runtime.description.xmlparse import XmlSyntaxError, parse
from plem_runtime.errors import MalformedFile


class Group(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    chains: tuple[tuple[str, str], ...] = ()  # (base_link, tip_link)
    joints: tuple[str, ...] = ()
    links: tuple[str, ...] = ()
    subgroups: tuple[str, ...] = ()
    line: int | None = None


class GroupState(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    group: str
    values: dict[str, float]
    line: int | None = None


class EndEffector(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    parent_link: str
    group: str
    parent_group: str | None = None


class VirtualJoint(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    type: str
    parent_frame: str
    child_link: str


class DisabledPair(msgspec.Struct, frozen=True, kw_only=True):
    link1: str
    link2: str
    reason: str = ""
    line: int | None = None


class Srdf(msgspec.Struct, frozen=True, kw_only=True):
    robot: str
    groups: tuple[Group, ...] = ()
    group_states: tuple[GroupState, ...] = ()
    end_effectors: tuple[EndEffector, ...] = ()
    virtual_joints: tuple[VirtualJoint, ...] = ()
    disable_collisions: tuple[DisabledPair, ...] = ()
    passive_joints: tuple[str, ...] = ()
    unknown: tuple[str, ...] = ()

    def group(self, name: str) -> Group | None:
        return next((g for g in self.groups if g.name == name), None)

    def state(self, group: str, name: str) -> GroupState | None:
        return next((s for s in self.group_states if s.group == group and s.name == name),
                    None)


class SrdfError(MalformedFile, ValueError):
    def __init__(self, findings: list[Finding]) -> None:
        super().__init__(findings[0].title)
        self.findings = findings


KNOWN = {"group", "group_state", "end_effector", "virtual_joint", "disable_collisions",
         "passive_joint", "enable_collisions", "disable_default_collisions", "link_sphere_approximation"}


def parse_srdf(text: str, *, file: str | None = None) -> tuple[Srdf, list[Finding]]:
    """Parse SRDF text. Raises SrdfError when it is not XML or not a <robot>."""
    try:
        doc = parse(text)
    except XmlSyntaxError as exc:
        raise SrdfError([finding(
            "PLEM501", "The SRDF is not valid XML", what="A well-formed SRDF document",
            why=f"XML parse error: {exc} (line {exc.line}, column {exc.column})",
            how="Fix the XML at that line", file=file, line=exc.line)]) from None
    root = doc.root
    if root.tag != "robot":
        raise SrdfError([finding(
            "PLEM501", "The SRDF has no <robot> root element",
            what="An SRDF whose root element is <robot name=...>",
            why=f"The root element is <{root.tag}>", how="Make <robot> the top element",
            file=file, line=doc.line(root))])
    findings: list[Finding] = []
    groups, states, effectors, virtuals, pairs, passive, unknown = [], [], [], [], [], [], []
    for el in root:
        tag = el.tag
        if tag == "group":
            groups.append(Group(
                name=el.get("name", ""),
                chains=tuple((c.get("base_link", ""), c.get("tip_link", ""))
                             for c in el.findall("chain")),
                joints=tuple(j.get("name", "") for j in el.findall("joint")),
                links=tuple(lk.get("name", "") for lk in el.findall("link")),
                subgroups=tuple(g.get("name", "") for g in el.findall("group")),
                line=doc.line(el)))
        elif tag == "group_state":
            values: dict[str, float] = {}
            for j in el.findall("joint"):
                raw = j.get("value", "")
                try:
                    # MoveIt allows several values for multi-DOF joints; take the first.
                    values[j.get("name", "")] = float(raw.split()[0])
                except (ValueError, IndexError):
                    findings.append(finding(
                        "PLEM503", f"group_state '{el.get('name')}' has a non-numeric value "
                                   f"for joint '{j.get('name')}'",
                        what="<joint name=... value=\"<number>\"/>", why=f"value=\"{raw}\"",
                        how="Give the joint position as a number (rad or m)", file=file,
                        line=doc.line(j)))
            states.append(GroupState(name=el.get("name", ""), group=el.get("group", ""),
                                     values=values, line=doc.line(el)))
        elif tag == "end_effector":
            effectors.append(EndEffector(
                name=el.get("name", ""), parent_link=el.get("parent_link", ""),
                group=el.get("group", ""), parent_group=el.get("parent_group")))
        elif tag == "virtual_joint":
            virtuals.append(VirtualJoint(
                name=el.get("name", ""), type=el.get("type", ""),
                parent_frame=el.get("parent_frame", ""), child_link=el.get("child_link", "")))
        elif tag == "disable_collisions":
            pairs.append(DisabledPair(link1=el.get("link1", ""), link2=el.get("link2", ""),
                                      reason=el.get("reason", ""), line=doc.line(el)))
        elif tag == "passive_joint":
            passive.append(el.get("name", ""))
        elif tag not in KNOWN:
            unknown.append(tag)
            findings.append(finding(
                "PLEM505", f"SRDF element <{tag}> is not used by this runtime",
                what="The SRDF elements MoveIt users write (group, group_state, "
                     "end_effector, virtual_joint, disable_collisions, passive_joint)",
                why=f"<{tag}> is kept and ignored",
                how="Nothing to do unless you expected it to take effect", file=file,
                line=doc.line(el)))
    srdf = Srdf(robot=root.get("name", ""), groups=tuple(groups), group_states=tuple(states),
                end_effectors=tuple(effectors), virtual_joints=tuple(virtuals),
                disable_collisions=tuple(pairs), passive_joints=tuple(passive),
                unknown=tuple(unknown))
    return srdf, findings


def group_chain(srdf: Srdf, model, name: str) -> tuple[str, str] | str:
    """The serial chain (base_link, tip_link) of SRDF group ``name``, the way MoveIt derives
    it: from its <chain>, or from the joints its <joint>s, <link>s (a link brings its parent
    joint) and <group>s name. The base is the parent link of the first actuated joint, the
    tip the deepest group link below the last one. Returns the reason (a str) when the group
    is not a serial chain: no actuated joint, or two on different branches."""
    g = srdf.group(name)
    if g is None:
        return f"there is no group '{name}'"
    if g.chains:
        return g.chains[0]
    by_child = {j.child: j for j in model.joints.values()}
    joints, links = group_members(srdf, model, name)
    return _serial_chain(model, by_child, joints, links, name)


def group_members(srdf: Srdf, model, name: str) -> tuple[dict, set[str]]:
    """The URDF joints (by name, in MoveIt's order: chains, joints, the parent joints of
    links, subgroups) and the links of SRDF group ``name``."""
    by_child = {j.child: j for j in model.joints.values()}
    joints: dict[str, object] = {}
    links: set[str] = set()

    def collect(group, seen: tuple[str, ...]) -> None:
        for base, tip in group.chains:
            for j in model.chain(base, tip) or []:
                joints[j.name] = j
            links.add(tip)
        for jn in group.joints:
            if jn in model.joints:
                joints[jn] = model.joints[jn]
        for ln in group.links:
            links.add(ln)
            if ln in by_child:
                joints[by_child[ln].name] = by_child[ln]
        for sub in group.subgroups:
            sg = srdf.group(sub)
            if sg is not None and sub not in seen:
                collect(sg, seen + (group.name,))

    g = srdf.group(name)
    if g is not None:
        collect(g, ())
    return joints, links


def _serial_chain(model, by_child, joints, links, name) -> tuple[str, str] | str:
    actuated = [j for j in joints.values() if j.actuated]
    if not actuated:
        return f"group '{name}' has no actuated joint"

    def ancestors(link: str) -> list[str]:  # joints from the root down to ``link``
        out: list[str] = []
        seen: set[str] = set()
        while link in by_child and link not in seen:  # bounded: a loop ends the walk
            seen.add(link)
            out.append(by_child[link].name)
            link = by_child[link].parent
        return out[::-1]

    paths = {j.name: ancestors(j.child) for j in actuated}
    ordered = sorted(actuated, key=lambda j: len(paths[j.name]))
    deepest = ordered[-1]
    line = paths[deepest.name]
    off = [j.name for j in ordered if j.name not in line]
    if off:
        return (f"group '{name}' is not a serial chain: joints '{off[0]}' and "
                f"'{deepest.name}' are on different branches of the URDF tree")
    first = ordered[0]
    span = line[line.index(first.name):]
    skipped = [jn for jn in span if model.joints[jn].actuated and jn not in joints]
    if skipped:
        return (f"group '{name}' is not a serial chain: it leaves out joint "
                f"'{skipped[0]}' between '{first.name}' and '{deepest.name}'")
    tip = deepest.child
    below = [ln for ln in links | {j.child for j in joints.values()}
             if ln != tip and deepest.name in ancestors(ln)]
    for ln in sorted(below, key=lambda x: -len(ancestors(x))):
        path = ancestors(ln)
        if all(not model.joints[jn].actuated for jn in path[path.index(deepest.name) + 1:]):
            tip = ln  # the deepest group link fixed below the last joint (a tool flange)
            break
    return first.parent, tip
