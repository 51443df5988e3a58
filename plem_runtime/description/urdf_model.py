"""The robot model read from an expanded URDF: links, joints, the actuated chain and the
``<ros2_control>`` blocks.

It is read with the standard XML parser, not yourdfpy: importing yourdfpy costs about 0.6 s
(its trimesh dependency pulls in scipy and shapely), while this parse takes well under a
millisecond for a 6-joint arm, and the nodes need only names, origins, axes and limits.

Actuated joints are the revolute, prismatic and continuous joints without ``<mimic>``, listed
in chain order: a depth-first walk from the root link, children in document order. The DOF is
their number.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import msgspec

from plem_runtime.description.findings import Finding, finding
from plem_runtime.description.xmlparse import XmlSyntaxError, parse
from plem_runtime.errors import MalformedFile

ACTUATED_TYPES = frozenset({"revolute", "prismatic", "continuous"})
KNOWN_TYPES = ACTUATED_TYPES | {"fixed", "floating", "planar"}
#: The largest |multiplier| and |offset| (rad or m) of a mimic joint the validator accepts
#: (PLEM215). A gripper's linkage or a gear coupling is within a few units; 1e308 passed,
#: and made every position past 1.8 rad infinite.
MIMIC_MAX_MULTIPLIER = 100.0
MIMIC_MAX_OFFSET = 100.0

Vec3 = tuple[float, float, float]


class Geometry(msgspec.Struct, frozen=True, kw_only=True):
    """A visual or collision shape. ``size`` is the box size, ``radius``/``length`` the
    cylinder, capsule or sphere; ``mesh`` the file name of a mesh."""

    kind: str
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    size: Vec3 | None = None
    radius: float | None = None
    length: float | None = None
    mesh: str | None = None
    scale: Vec3 | None = None


class Link(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    collisions: tuple[Geometry, ...] = ()
    visuals: tuple[Geometry, ...] = ()


class Joint(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    type: str
    parent: str
    child: str
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 = (1.0, 0.0, 0.0)
    #: URDF <limit>: lower/upper in rad or m, velocity in rad/s or m/s, effort in Nm or N.
    lower: float | None = None
    upper: float | None = None
    velocity: float | None = None
    effort: float | None = None
    mimic: str | None = None
    mimic_multiplier: float = 1.0  # position = multiplier * mimicked + offset
    mimic_offset: float = 0.0

    @property
    def actuated(self) -> bool:
        return self.type in ACTUATED_TYPES and self.mimic is None


class Interface(msgspec.Struct, frozen=True):
    name: str
    params: dict[str, str] = {}


class Ros2ControlJoint(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    command_interfaces: tuple[Interface, ...] = ()
    state_interfaces: tuple[Interface, ...] = ()

    def command_names(self) -> list[str]:
        return [i.name for i in self.command_interfaces]

    def state_names(self) -> list[str]:
        return [i.name for i in self.state_interfaces]


class Ros2ControlBlock(msgspec.Struct, frozen=True, kw_only=True):
    """One ``<ros2_control name=... type=system>`` block."""

    name: str
    type: str
    plugin: str | None
    params: dict[str, str] = {}
    joints: tuple[Ros2ControlJoint, ...] = ()
    sensors: tuple[str, ...] = ()
    gpios: tuple[str, ...] = ()


class RobotModel(msgspec.Struct, frozen=True, kw_only=True):
    name: str
    links: dict[str, Link]
    joints: dict[str, Joint]
    root_link: str
    #: Actuated joint names in chain order.
    actuated: tuple[str, ...]
    ros2_control: tuple[Ros2ControlBlock, ...] = ()

    @property
    def dof(self) -> int:
        return len(self.actuated)

    def actuated_joints(self) -> list[Joint]:
        return [self.joints[n] for n in self.actuated]

    def chain(self, base: str, tip: str) -> list[Joint] | None:
        """The joints from link ``base`` down to link ``tip``, or None if tip is not below.

        Bounded: a link met twice (a kinematic loop, which :func:`parse_urdf` refuses, in a
        model built some other way) ends the walk with None, as a tip that is not below
        (an SRDF chain over a loop hung the validator, growing 50 MB/s)."""
        by_child = {j.child: j for j in self.joints.values()}
        out: list[Joint] = []
        seen: set[str] = set()
        link = tip
        while link != base:
            joint = by_child.get(link)
            if joint is None or link in seen:
                return None
            seen.add(link)
            out.append(joint)
            link = joint.parent
        out.reverse()
        return out

    def mimic_chain(self, name: str) -> list[Joint]:
        """Joint ``name``, then the joint it mimics, and so on: up to the first joint that
        is no mimic joint, a name that is no joint (the list ends before it), or a joint
        met twice (a mimic cycle: the list ends with it again). Bounded by the joints."""
        out: list[Joint] = []
        seen: set[str] = set()
        joint = self.joints.get(name)
        while joint is not None:
            out.append(joint)
            if joint.name in seen or joint.mimic is None:
                break
            seen.add(joint.name)
            joint = self.joints.get(joint.mimic)
        return out

    def mimic_source(self, name: str) -> tuple[str, float, float] | None:
        """For a mimic joint: the moving joint it follows in the end, and the multiplier and
        offset that give its position from that joint's (a mimic of a mimic composed, as
        MoveIt resolves it). None for a joint that mimics nothing, or whose chain ends at no
        joint, at a joint that does not move, or in a cycle (the validator's PLEM216)."""
        chain = self.mimic_chain(name)
        if len(chain) < 2 or chain[0].mimic is None:
            return None
        source = chain[-1]
        if source.mimic is not None or source.type not in ACTUATED_TYPES:
            return None  # a cycle (or a name that is no joint), or a joint that never moves
        multiplier, offset = 1.0, 0.0
        for joint in chain[:-1]:
            offset += multiplier * joint.mimic_offset
            multiplier *= joint.mimic_multiplier
        return source.name, multiplier, offset

    def ros2_control_joint(self, name: str) -> Ros2ControlJoint | None:
        for block in self.ros2_control:
            for j in block.joints:
                if j.name == name:
                    return j
        return None


class UrdfError(MalformedFile, ValueError):
    """The expanded URDF cannot be turned into a model; carries the findings."""

    def __init__(self, findings: list[Finding]) -> None:
        super().__init__(findings[0].title if findings else "invalid URDF")
        self.findings = findings


def _floats(text: str | None, n: int, default: tuple) -> tuple:
    if text is None:
        return default
    parts = text.split()
    if len(parts) != n:
        raise ValueError(f"expected {n} numbers, got {text!r}")
    values = tuple(float(p) for p in parts)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"not finite: {text!r}")
    return values


def _opt_float(el: ET.Element | None, attr: str,
               default: float | None = None) -> float | None:
    if el is None or el.get(attr) is None:
        return default
    value = float(el.get(attr))
    if not math.isfinite(value):
        raise ValueError(f"{attr}={el.get(attr)!r} is not finite")
    return value


def _geometry(el: ET.Element) -> Geometry | None:
    geom = el.find("geometry")
    if geom is None or len(geom) == 0:
        return None
    origin = el.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, (0.0, 0.0, 0.0))
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, (0.0, 0.0, 0.0))
    shape = geom[0]
    kind = shape.tag
    if kind == "box":
        return Geometry(kind=kind, xyz=xyz, rpy=rpy, size=_floats(shape.get("size"), 3, None))
    if kind in ("cylinder", "capsule"):
        return Geometry(kind=kind, xyz=xyz, rpy=rpy, radius=_opt_float(shape, "radius"),
                        length=_opt_float(shape, "length"))
    if kind == "sphere":
        return Geometry(kind=kind, xyz=xyz, rpy=rpy, radius=_opt_float(shape, "radius"))
    if kind == "mesh":
        scale = shape.get("scale")
        return Geometry(kind=kind, xyz=xyz, rpy=rpy, mesh=shape.get("filename"),
                        scale=_floats(scale, 3, None) if scale else None)
    return Geometry(kind=kind, xyz=xyz, rpy=rpy)


def _interfaces(el: ET.Element, tag: str) -> tuple[Interface, ...]:
    out = []
    for itf in el.findall(tag):
        params = {p.get("name", ""): (p.text or "").strip() for p in itf.findall("param")}
        out.append(Interface(itf.get("name", ""), params))
    return tuple(out)


def parse_ros2_control(robot: ET.Element) -> tuple[Ros2ControlBlock, ...]:
    blocks = []
    for rc in robot.iter("ros2_control"):
        hw = rc.find("hardware")
        plugin = None
        params: dict[str, str] = {}
        if hw is not None:
            plugin = (hw.findtext("plugin") or "").strip() or None
            params = {p.get("name", ""): (p.text or "").strip() for p in hw.findall("param")}
        joints = tuple(
            Ros2ControlJoint(
                name=j.get("name", ""),
                command_interfaces=_interfaces(j, "command_interface"),
                state_interfaces=_interfaces(j, "state_interface"),
            )
            for j in rc.findall("joint")
        )
        blocks.append(Ros2ControlBlock(
            name=rc.get("name", ""), type=rc.get("type", ""), plugin=plugin, params=params,
            joints=joints, sensors=tuple(s.get("name", "") for s in rc.findall("sensor")),
            gpios=tuple(g.get("name", "") for g in rc.findall("gpio")),
        ))
    return tuple(blocks)


def _loop_through(joint: Joint, joints: dict[str, Joint], child_of: dict[str, str]) -> str:
    """", closing the loop a -> b -> a" when ``joint`` (a second parent of its child)
    closes one: its parent link lies below its child. Bounded by the number of links."""
    path = [joint.parent]
    link = joint.parent
    for _ in range(len(joints) + 1):
        parent_joint = child_of.get(link)
        if parent_joint is None:
            return ""
        link = joints[parent_joint].parent
        path.append(link)
        if link == joint.child:
            loop = " -> ".join(reversed(path[:12])) + (" -> ..." if len(path) > 12 else "")
            return f", closing the kinematic loop {loop} -> {joint.child}"
    return ""


def parse_urdf(text: str, *, file: str | None = None) -> tuple[RobotModel, list[Finding]]:
    """Read a model from expanded URDF text.

    Returns the model and warnings-level structural findings; raises :class:`UrdfError` when
    no usable model can be built (invalid XML, no <robot>, a broken tree).
    """
    robot = _robot_element(text, file)
    findings: list[Finding] = []
    links = _links(robot, file, findings)
    joints = _joints(robot, file, findings)
    _check_joint_links(joints, links, file, findings)
    root, order = _tree(links, joints, file, findings)
    by_child = {j.child: j for j in joints.values()}
    chain_order = [by_child[link] for link in order if link in by_child]
    actuated = tuple(j.name for j in chain_order if j.actuated)
    model = RobotModel(
        name=robot.get("name", ""), links=links, joints=joints, root_link=root,
        actuated=actuated, ros2_control=parse_ros2_control(robot),
    )
    return model, findings


def _robot_element(text: str, file: str | None) -> ET.Element:
    """PLEM203: the document's ``<robot>`` root, or a UrdfError."""
    def fail(title: str, what: str, why: str, how: str, line=None) -> UrdfError:
        return UrdfError([finding("PLEM203", title, what=what, why=why, how=how, file=file,
                                  line=line)])

    try:
        doc = parse(text)
    except XmlSyntaxError as exc:
        raise fail("The URDF is not valid XML", "A well-formed URDF document",
                   f"XML parse error: {exc} (line {exc.line}, column {exc.column})",
                   "Fix the XML of the URDF or the xacro it came from", exc.line) from None
    robot = doc.root
    if robot.tag != "robot":
        raise fail("The URDF has no <robot> root element",
                   "A URDF whose root element is <robot name=...>",
                   f"The root element is <{robot.tag}>",
                   "Make <robot> the top element of the URDF")
    return robot


def _links(robot: ET.Element, file: str | None, findings: list[Finding]) -> dict[str, Link]:
    """Every ``<link>`` by name (PLEM204 for a duplicate or a malformed geometry)."""
    links: dict[str, Link] = {}
    for el in robot.findall("link"):
        name = el.get("name", "")
        if name in links:
            findings.append(finding(
                "PLEM204", f"Link '{name}' is defined twice", what="Unique link names",
                why=f"Two <link name=\"{name}\"> elements", how="Rename or remove one",
                file=file))
            continue
        try:
            links[name] = Link(
                name=name,
                collisions=tuple(g for g in map(_geometry, el.findall("collision")) if g),
                visuals=tuple(g for g in map(_geometry, el.findall("visual")) if g),
            )
        except (ValueError, TypeError) as exc:
            findings.append(finding(
                "PLEM204", f"Link '{name}' has a malformed geometry",
                what="<origin xyz/rpy> of three numbers and numeric shape sizes",
                why=str(exc), how="Fix the numbers in that link's <visual>/<collision>",
                file=file))
            links[name] = Link(name=name)
    return links


def _joints(robot: ET.Element, file: str | None, findings: list[Finding]
            ) -> dict[str, Joint]:
    """Every well-formed ``<joint>`` by name; the others are findings and left out."""
    joints: dict[str, Joint] = {}
    for el in robot.findall("joint"):
        name = el.get("name", "")
        if name in joints:
            findings.append(finding(
                "PLEM204", f"Joint '{name}' is defined twice", what="Unique joint names",
                why=f"Two <joint name=\"{name}\"> elements", how="Rename or remove one",
                file=file))
            continue
        joint = _joint(el, name, file, findings)
        if joint is not None:
            joints[name] = joint
    return joints


def _joint(el: ET.Element, name: str, file: str | None, findings: list[Finding]
           ) -> Joint | None:
    """One ``<joint>``: its type (PLEM204, PLEM212), its links and numbers (PLEM204)."""
    jtype = el.get("type", "")
    parent = el.find("parent")
    child = el.find("child")
    if jtype not in KNOWN_TYPES:
        findings.append(finding(
            "PLEM204", f"Joint '{name}' has an unknown type '{jtype}'",
            what="type is one of " + ", ".join(sorted(KNOWN_TYPES)),
            why=f"type=\"{jtype}\"", how="Fix the joint type", file=file))
        return None
    if jtype in ("floating", "planar"):
        findings.append(finding(
            "PLEM212", f"Joint '{name}' is {jtype}, which the runtime cannot drive",
            what="Actuated joints are revolute, prismatic or continuous; others fixed",
            why=f"type=\"{jtype}\"",
            how="Make it fixed, or model it as revolute/prismatic joints", file=file))
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        findings.append(finding(
            "PLEM204", f"Joint '{name}' lacks <parent link> or <child link>",
            what="Every joint names its parent and child link",
            why="Missing <parent link=...> or <child link=...>",
            how="Add both elements", file=file))
        return None
    try:
        origin = el.find("origin")
        limit = el.find("limit")
        axis = el.find("axis")
        mimic = el.find("mimic")
        joint = Joint(
            name=name, type=jtype, parent=parent.get("link"), child=child.get("link"),
            xyz=_floats(origin.get("xyz") if origin is not None else None, 3,
                        (0.0, 0.0, 0.0)),
            rpy=_floats(origin.get("rpy") if origin is not None else None, 3,
                        (0.0, 0.0, 0.0)),
            axis=_floats(axis.get("xyz") if axis is not None else None, 3,
                         (1.0, 0.0, 0.0)),
            lower=_opt_float(limit, "lower"), upper=_opt_float(limit, "upper"),
            velocity=_opt_float(limit, "velocity"), effort=_opt_float(limit, "effort"),
            mimic=mimic.get("joint") if mimic is not None else None,
            mimic_multiplier=_opt_float(mimic, "multiplier", 1.0),
            mimic_offset=_opt_float(mimic, "offset", 0.0),
        )
    except (ValueError, TypeError) as exc:
        findings.append(finding(
            "PLEM204", f"Joint '{name}' has malformed numbers",
            what="<origin>, <axis> and <limit> with numeric values",
            why=str(exc), how="Fix that joint's numbers", file=file))
        return None
    if joint.type != "fixed" and math.hypot(*joint.axis) < 1e-9:
        findings.append(finding(
            "PLEM204", f"Joint '{name}' has a zero axis", what="A non-zero <axis xyz>",
            why=f"axis {joint.axis}", how="Set the joint axis, e.g. 0 0 1", file=file))
    return joint


def _check_joint_links(joints: dict[str, Joint], links: dict[str, Link], file: str | None,
                       findings: list[Finding]) -> None:
    """PLEM204: a joint's parent or child is not a link."""
    for j in joints.values():
        for role, link in (("parent", j.parent), ("child", j.child)):
            if link not in links:
                findings.append(finding(
                    "PLEM204", f"Joint '{j.name}' names {role} link '{link}', which does "
                               "not exist",
                    what="Joints connect links defined in the URDF",
                    why=f"No <link name=\"{link}\">",
                    how="Define the link or fix the joint's link name", file=file))


def _tree(links: dict[str, Link], joints: dict[str, Joint], file: str | None,
          findings: list[Finding]) -> tuple[str, list[str]]:
    """The root link and every link in depth-first order (children in document order);
    a UrdfError (with ``findings`` so far) when the links are not one tree."""
    children: dict[str, list[Joint]] = {}
    child_of: dict[str, str] = {}
    closing: list[Finding] = []  # links with a second parent: not a tree
    for j in joints.values():
        if j.child in child_of:
            closing.append(finding(
                "PLEM204", f"Link '{j.child}' has two parent joints",
                what="A tree: every link but the root has exactly one parent joint (URDF "
                     "describes no kinematic loops)",
                why=f"Joints '{child_of[j.child]}' and '{j.name}' both have child "
                    f"'{j.child}'" + _loop_through(j, joints, child_of),
                how="Remove one of the joints (a closed chain is modelled as a tree, with "
                    "the closing joint left out or as a mimic joint)", file=file))
            continue  # the first parent stays: every later walk sees one tree
        child_of[j.child] = j.name
        children.setdefault(j.parent, []).append(j)
    if closing:
        # no usable model: its walks (chains, ancestors, the chain order) would go round a
        # loop, and every later check would report what the loop made of the tree
        raise UrdfError(findings + closing)
    roots = [name for name in links if name not in child_of]
    if len(roots) != 1:
        raise UrdfError(findings + [finding(
            "PLEM204", "The URDF is not a single tree",
            what="Exactly one root link (a link that is no joint's child)",
            why=f"Root links found: {', '.join(roots) or 'none (a cycle)'}",
            how="Connect every link to the tree with a joint", file=file)])
    order: list[str] = []
    seen: set[str] = set()
    stack = [roots[0]]
    while stack:
        link = stack.pop()
        if link in seen:
            continue
        seen.add(link)
        for j in reversed(children.get(link, [])):
            stack.append(j.child)
        order.append(link)
    unreachable = set(links) - seen
    if unreachable:
        raise UrdfError(findings + [finding(
            "PLEM204", "Some links are not connected to the root",
            what="One connected tree of links and joints",
            why="Not reachable from the root: " + ", ".join(sorted(unreachable)),
            how="Add joints connecting them (or remove a cycle)", file=file)])
    return roots[0], order
