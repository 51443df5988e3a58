"""The SRDF: MoveIt's semantic description, the parts MoveIt users write.

Groups (chains, joints, links, subgroups), ``group_state``, ``end_effector``,
``virtual_joint``, ``disable_collisions`` and ``passive_joint``. Unknown elements are kept in
:attr:`Srdf.unknown` and reported as a warning (PLEM505), never as an error.
"""

from __future__ import annotations

import msgspec

from plem_runtime.description.findings import Finding, finding
from plem_runtime.description.xmlparse import XmlSyntaxError, parse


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


class SrdfError(ValueError):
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
