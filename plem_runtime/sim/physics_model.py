"""The MuJoCo model of a robot, made from its package's own URDF with no hand work.

:func:`build` takes the expanded URDF and the launch plan's joints and returns the MJCF
(:class:`SimModel`) that the RT driver's ``mujoco`` backend steps and the camera component
renders: both load the same file from the launch folder, so their state vectors agree.

What it does to the URDF, in order (each choice is the documented default of a peer's or
the physics' own, written down here):

- meshes: ``package://`` and ``file://`` resolved through the package path; STL and OBJ
  used as they are, DAE (and any other format trimesh reads) converted to OBJ once and cached
  by content (:mod:`.mesh_convert`); a mesh that is not found drops its ``<visual>`` or
  ``<collision>`` (named in :attr:`SimModel.notes`), as the planner skips it;
- MuJoCo's URDF compiler keeps fixed links (``fusestatic="false"``: a camera or the tool
  flange is a body of its own) and visuals (``discardvisual="false"``: group 1, no contact);
  inertias, joint ranges, damping and friction are the URDF's; a link without ``<inertial>``
  weighs :data:`MIN_MASS` (MuJoCo's ``boundmass``), as Gazebo gives such a link a token mass;
- the arm does not collide with itself (self-collision is the planner's to avoid: vendor
  collision meshes of adjacent-but-one links often overlap at rest); it collides with the
  scene, and the scene with itself (``contype``/``conaffinity`` bits :data:`ROBOT_BITS`);
- gravity is compensated through the actuators (``gravcomp=1`` on every body of the robot,
  ``actuatorgravcomp`` on its joints), so that ``qfrc_actuator`` (the effort the driver reports)
  carries the gravity load and saturates with the servo at the URDF's effort limit (the
  joint's ``actuatorfrcrange``);
- each actuated joint gets a position servo and a velocity servo (the command's velocity as
  feedforward): ``kp = M w^2``, ``kv = 2 M w`` with ``M`` the joint's diagonal of the mass
  matrix at the start pose and ``w = 2 pi`` :data:`BANDWIDTH_HZ`, critically damped, so that
  every joint tracks alike whatever its link weighs (no gains for the user to tune); the
  integrator is ``implicitfast`` (the velocity servo is implicit: stable at 1 ms);
- a ``<mimic>`` joint (which MuJoCo drops) becomes an equality constraint;
- the scene (:func:`default_scene`: a floor and a light, or ``scene:=<file.xml>``), a camera
  ``scene`` that looks at the robot unless the scene names one, and the cameras a launch file
  attaches to links (``cameras: {wrist: {link: tool0, pos: [0, 0, 0.05]}}``).
"""

from __future__ import annotations

import contextlib
import logging
import math
import tempfile
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from plem_runtime.description import xmlparse
from plem_runtime.description.package_path import PackagePath, resolve_mesh
from plem_runtime.errors import PlemError
from plem_runtime.sim.mesh_convert import CACHE_FOLDER, MeshConversionError, native_mesh

log = logging.getLogger("plem.sim")

INSTALL = "pip install 'plem-runtime[sim]'"
#: Hz: the servo's bandwidth (critically damped). 15 Hz tracks a 5 rad/s^2 move within
#: 0.6 mrad, and is stable at the driver's 1 ms step with the implicit velocity servo.
BANDWIDTH_HZ = 15.0
#: kg, m^2: the mass and inertia of a link that gives none (MuJoCo's boundmass and
#: boundinertia): a moving body must have some.
MIN_MASS, MIN_INERTIA = 1e-3, 1e-6
#: contype, conaffinity of the robot's collision geoms: 2, 1 (never each other, always the
#: scene's, whose geoms keep MuJoCo's 1, 1).
ROBOT_BITS = (2, 1)
#: The default camera's name, and its image's field of view (degrees).
SCENE_CAMERA = "scene"
FOVY = 45.0
#: A launch-file camera's keys: the link it is fixed to, its position (m) and orientation
#: (quaternion w x y z) in the link's frame, and its field of view. The default orientation
#: looks along the link's +z (out of a tool flange): MuJoCo's camera looks along its -z.
CAMERA_KEYS = {"link", "pos", "quat", "fovy"}
FLANGE_VIEW = (0.0, 1.0, 0.0, 0.0)


def mujoco_module():
    """``import mujoco``, or the error that says how to install it."""
    try:
        import mujoco
    except ImportError as exc:
        raise PlemError(
            "simulator:=mujoco needs MuJoCo, which is not installed",
            what="The mujoco package from PyPI (4.x), the sim extra of plem-runtime",
            why=f"import mujoco failed: {exc}",
            how=f"Install it with {INSTALL} (the test extra includes it), or use "
                "simulator:=kinematic (the default)") from None
    return mujoco


@dataclass
class SimModel:
    """What :func:`build` made."""

    xml: str  # the MJCF, meshes by absolute path
    joints: list[str]  # the actuated joints, in the plan's order
    cameras: list[str]  # every camera the model has, by name
    notes: list[str] = field(default_factory=list)  # what was dropped or converted
    #: body -> (low corner, high corner): the scene's success regions (.scene)
    success: dict[str, tuple[list[float], list[float]]] = field(default_factory=dict)


#: The words of a note that says the model lacks something the URDF has (a warning in
#: ``plem validate-description simulator:=mujoco``); the other notes say what was converted.
LOSSES = ("left out", "left free", "weighs")


def is_loss(note: str) -> bool:
    return any(word in note for word in LOSSES)


def model_error(title: str, why: str, how: str, file: str | None = None) -> PlemError:
    return PlemError(title, what="A MuJoCo model made from the package's URDF (and the "
                                 "scene), as simulator:=mujoco runs it",
                     why=why, how=how, file=file)


# the URDF -------------------------------------------------------------------------------

@dataclass
class _Mimic:
    joint: str
    leader: str
    multiplier: float
    offset: float


def _meshes(root: ET.Element, package_path: PackagePath, cache_dir: Path,
            notes: list[str]) -> None:
    """Point every mesh at a file MuJoCo reads; drop the geometry of one that is missing."""
    for link in root.findall("link"):
        for kind in ("visual", "collision"):
            for element in link.findall(kind):
                mesh = element.find("geometry/mesh")
                if mesh is None:
                    continue
                uri = mesh.get("filename", "")
                path = resolve_mesh(uri, package_path)
                why = None
                if path is None or not path.exists():
                    why = "not found through the package path"
                else:
                    try:
                        native, how = native_mesh(path, cache_dir)
                        mesh.set("filename", str(native))
                        if how == "converted":
                            notes.append(f"{link.get('name')}: {kind} mesh {uri} converted "
                                         "to OBJ")
                        continue
                    except (OSError, MeshConversionError) as exc:
                        why = str(exc)
                link.remove(element)
                notes.append(f"{link.get('name')}: {kind} mesh {uri} left out ({why})")


def _mimics(root: ET.Element) -> list[_Mimic]:
    out = []
    for joint in root.findall("joint"):
        mimic = joint.find("mimic")
        if mimic is not None and mimic.get("joint"):
            out.append(_Mimic(joint.get("name", ""), mimic.get("joint", ""),
                              float(mimic.get("multiplier", "1") or 1),
                              float(mimic.get("offset", "0") or 0)))
    return out


def _no_inertial(root: ET.Element, notes: list[str]) -> None:
    """Name the moving links without ``<inertial>`` (KUKA gives none): MuJoCo weighs such a
    link from its collision geometry (1000 kg/m^3, its default density; visuals weigh
    nothing), or at :data:`MIN_MASS` when it has none (KUKA's meshes are not shipped)."""
    moving = {child.get("link") for j in root.findall("joint")
              if j.get("type") not in (None, "fixed") and (child := j.find("child")) is not None}
    light = [link for link in root.findall("link")
             if link.find("inertial") is None and link.get("name") in moving]
    solid = [link.get("name", "") for link in light if link.find("collision") is not None]
    token = [link.get("name", "") for link in light if link.find("collision") is None]
    if solid:
        notes.append(f"no <inertial> on {', '.join(solid)}: weighed from the collision "
                     "geometry at 1000 kg/m^3")
    if token:
        notes.append(f"no <inertial> and no collision geometry on {', '.join(token)}: each "
                     f"weighs {MIN_MASS * 1e3:g} g (the efforts lack their gravity load)")


def prepare_urdf(urdf_xml: str, package_path: PackagePath, cache_dir: Path,
                 notes: list[str]) -> tuple[str, list[_Mimic]]:
    """The URDF as MuJoCo's URDF compiler is to read it, and its mimic joints."""
    root = xmlparse.parse(urdf_xml).root
    for old in root.findall("mujoco"):  # a vendor's own compiler settings: ours decide
        root.remove(old)
    _meshes(root, package_path, cache_dir, notes)
    _no_inertial(root, notes)
    compiler = ET.Element("compiler", {
        "strippath": "false", "fusestatic": "false", "discardvisual": "false",
        "balanceinertia": "true", "boundmass": repr(MIN_MASS),
        "boundinertia": repr(MIN_INERTIA), "angle": "radian"})
    extension = ET.Element("mujoco")
    extension.append(compiler)
    root.insert(0, extension)
    return ET.tostring(root, encoding="unicode"), _mimics(root)


# the scene ------------------------------------------------------------------------------

def default_scene() -> str:
    """A floor and a light: the scene when no ``scene:=`` is given."""
    return ('<mujoco model="plem_scene">'
            '<asset><texture name="grid" type="2d" builtin="checker" rgb1=".82 .82 .8" '
            'rgb2=".72 .72 .7" width="256" height="256"/>'
            '<material name="grid" texture="grid" texrepeat="8 8"/></asset>'
            '<worldbody><light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>'
            '<light name="fill" pos="2 -2 3" dir="-1 1 -1.5" diffuse=".4 .4 .4"/>'
            '<geom name="floor" type="plane" size="0 0 0.05" material="grid"/>'
            '</worldbody></mujoco>')


@contextlib.contextmanager
def _quiet(mujoco) -> Iterator[list[str]]:
    """MuJoCo's warnings (printed on stdout by default) into a list, for this block."""
    said: list[str] = []
    before = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(said.append)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield said
        said.extend(str(w.message) for w in caught)
    finally:
        mujoco.set_mju_user_warning(before)


def _scene_spec(mujoco, scene: Path | None):
    if scene is None:
        return mujoco.MjSpec.from_string(default_scene())
    try:
        spec = mujoco.MjSpec.from_file(str(scene))
        # the model is saved into the launch folder: the scene's assets by absolute path
        folder = scene.resolve().parent
        spec.meshdir = str(folder / (spec.meshdir or ""))
        spec.texturedir = str(folder / (spec.texturedir or ""))
        return spec
    except Exception as exc:  # MuJoCo raises ValueError with its parser's text
        raise model_error(f"The scene {scene} is not a MuJoCo model", why=str(exc),
                          how="Fix the MJCF file (MuJoCo's `simulate` shows where), or "
                              "leave scene:= out for a floor and a light",
                          file=str(scene)) from None


def _robot_spec(mujoco, urdf: str, joints: Sequence[Any]):
    try:
        robot = mujoco.MjSpec.from_string(urdf)
    except Exception as exc:
        raise model_error("MuJoCo cannot read the package's URDF", why=str(exc),
                          how="Check the URDF (plem validate-description), or run "
                              "simulator:=kinematic") from None
    names = {j.name for j in robot.joints}
    missing = [j.name for j in joints if j.name not in names]
    if missing:
        raise model_error("MuJoCo's model lacks joints the plan has",
                          why=f"Not in the model: {', '.join(missing)}",
                          how="Report it with the URDF; use simulator:=kinematic meanwhile")
    for body in robot.bodies:
        body.gravcomp = 1.0
    for geom in robot.geoms:
        if geom.contype or geom.conaffinity:
            geom.contype, geom.conaffinity = ROBOT_BITS
    for j in joints:
        joint = robot.joint(j.name)
        joint.actgravcomp = True
        if j.max_effort:  # 0 or none (KUKA's effort="0"): no limit given, none applied
            joint.actfrclimited = True
            joint.actfrcrange = [-float(j.max_effort), float(j.max_effort)]
    return robot


def _look_at(target: np.ndarray, eye: np.ndarray) -> list[float]:
    """``xyaxes`` of a camera at ``eye`` looking at ``target`` (z up)."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return [*right.tolist(), *up.tolist()]


def _cameras(mujoco, spec, model, data, robot_bodies: list[str],
             extra: dict[str, dict]) -> None:
    """The default ``scene`` camera (unless the scene has one) and the link cameras."""
    names = {c.name for c in spec.cameras}
    if SCENE_CAMERA not in names:
        points = np.array([data.xpos[model.body(b).id] for b in robot_bodies] or [[0, 0, 0]])
        low, high = points.min(axis=0), points.max(axis=0)
        target = (low + high) / 2
        reach = max(0.6, float(np.linalg.norm(high - low)))
        eye = target + reach * np.array([1.3, -1.3, 0.9])
        spec.worldbody.add_camera(name=SCENE_CAMERA, pos=eye.tolist(),
                                  xyaxes=_look_at(target, eye), fovy=FOVY)
    for name, params in extra.items():
        unknown = set(params) - CAMERA_KEYS
        link = params.get("link")
        if unknown or not link or not isinstance(link, str) or name in names or \
                name == SCENE_CAMERA:
            why = (f"unknown keys {sorted(unknown)}" if unknown else
                   "no link given" if not link else f"link {link!r} is not a link's name"
                   if not isinstance(link, str) else "a camera of that name exists")
            raise model_error(f"Camera '{name}' cannot be added", why=why,
                              how=f"Give cameras: {{{name}: {{link: <a URDF link>, pos: "
                                  "[x, y, z], quat: [w, x, y, z], fovy: 60}}}}")
        body = spec.body(link)
        if body is None:
            raise model_error(f"Camera '{name}' names link '{link}', which the model lacks",
                              why="No body of that name", how="Name a link of the URDF")
        try:
            pos = [float(x) for x in params.get("pos", (0, 0, 0))]
            quat = [float(x) for x in params.get("quat", FLANGE_VIEW)]
            fovy = float(params.get("fovy", 60.0))
            if len(pos) != 3 or len(quat) != 4 or not all(map(math.isfinite, pos + quat)) \
                    or not 0 < fovy < 180 or not any(quat):
                raise ValueError("pos: 3 numbers, quat: 4 (not all 0), fovy: (0, 180) degrees")
        except (TypeError, ValueError) as exc:  # a launch file's text, a list of two
            raise model_error(f"Camera '{name}' has no usable pose or field of view",
                              why=f"{params!r}: {exc}",
                              how=f"Give cameras: {{{name}: {{link: {link}, pos: [x, y, z], "
                                  "quat: [w, x, y, z], fovy: 60}}}}") from None
        body.add_camera(name=name, pos=pos, quat=quat, fovy=fovy)


def _servos(spec, model, data, mujoco, joints: Sequence[Any]) -> None:
    """A position and a velocity servo per actuated joint, gains from its inertia."""
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)  # mujoco 4: (m, d, dst)
    w = 2 * math.pi * BANDWIDTH_HZ
    for j in joints:
        m = float(mass[model.joint(j.name).dofadr[0]][model.joint(j.name).dofadr[0]])
        kp, kv = m * w * w, 2 * m * w
        spec.add_actuator(name=f"{j.name}/position", target=j.name,
                          trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_position(kp=kp, kv=0.0)
        spec.add_actuator(name=f"{j.name}/velocity", target=j.name,
                          trntype=mujoco.mjtTrn.mjTRN_JOINT).set_to_velocity(kv=kv)


def _equalities(mujoco, spec, mimics: list[_Mimic], actuated: set[str],
                notes: list[str]) -> None:
    """An equality per ``<mimic>`` whose two joints MuJoCo has (a mimic of a fixed joint,
    or of a joint the URDF lacks, is left out and named, as robot_state_publisher ignores
    it); a mimic joint that is actuated itself keeps its servo, not the equality. The leader
    need not be actuated: a passive leader moves with whatever moves it, and the follower
    with it."""
    names = {j.name for j in spec.joints}
    for mimic in mimics:
        why = ("it is actuated itself (its servo drives it)" if mimic.joint in actuated else
               f"MuJoCo's model has no joint '{mimic.joint}'" if mimic.joint not in names else
               f"its leader '{mimic.leader}' is not a moving joint of the model"
               if mimic.leader not in names else None)
        if why:
            notes.append(f"mimic joint {mimic.joint} left free of {mimic.leader}: {why}")
            continue
        spec.add_equality(type=mujoco.mjtEq.mjEQ_JOINT, name1=mimic.joint,
                          name2=mimic.leader,
                          data=[mimic.offset, mimic.multiplier] + [0.0] * 10)
        notes.append(f"mimic joint {mimic.joint} follows {mimic.leader} (an equality)")


def _at_start(mujoco, model, joints: Sequence[Any]):
    data = mujoco.MjData(model)
    for j in joints:
        data.qpos[model.joint(j.name).qposadr[0]] = float(j.initial)
    mujoco.mj_forward(model, data)
    return data


def _compile(spec, what: str):
    try:
        return spec.compile()
    except Exception as exc:
        raise model_error(f"MuJoCo cannot compile the {what}", why=str(exc),
                          how="Fix what MuJoCo names (a mesh, an inertia, a scene element), "
                              "or run simulator:=kinematic") from None


def success_regions(mujoco, model) -> dict[str, tuple[list[float], list[float]]]:
    """The scene's success regions: ``<numeric name="success/<body>" data="x0 y0 z0 x1 y1
    z1"/>``, the box the body's origin must be in."""
    out = {}
    for i in range(model.nnumeric):
        name = model.numeric(i).name
        if not name.startswith("success/"):
            continue
        body = name[len("success/"):]
        values = list(model.numeric(i).data)
        if len(values) != 6 or mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body) < 0:
            raise model_error(f"The scene's success check '{name}' is not a region of a body",
                              why=f"{len(values)} numbers, body '{body}'",
                              how=f'Write <numeric name="success/<body>" data="x0 y0 z0 x1 '
                                  'y1 z1"/> for a body of the scene')
        out[body] = ([float(v) for v in values[:3]], [float(v) for v in values[3:]])
    return out


def build(urdf_xml: str, joints: Sequence[Any], package_path: PackagePath, *,
          cache_dir: Path | None, scene: Path | None = None,
          cameras: dict[str, dict] | None = None, period: float = 0.001) -> SimModel:
    """The MJCF of the robot in its scene. ``joints``: the plan's (name, initial,
    max_effort); ``cache_dir``: the launch folder's mesh cache (None: a temporary one, for a
    check whose model is thrown away); ``period``: the physics step (s), the driver's."""
    mujoco = mujoco_module()
    with contextlib.ExitStack() as stack:
        if cache_dir is None:
            cache_dir = Path(stack.enter_context(tempfile.TemporaryDirectory())) / CACHE_FOLDER
        notes: list[str] = []
        urdf, mimics = prepare_urdf(urdf_xml, package_path, cache_dir, notes)
        said = stack.enter_context(_quiet(mujoco))
        robot = _robot_spec(mujoco, urdf, joints)
        robot_bodies = [b.name for b in robot.bodies if b.name and b.name != "world"]
        spec = _scene_spec(mujoco, scene)
        spec.option.timestep = float(period)
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        # the saved MJCF has the scene's <compiler>, not the URDF's: the bounds go there too,
        # or a link without <inertial> (KUKA's) compiles here and fails in the driver
        spec.compiler.boundmass, spec.compiler.boundinertia = MIN_MASS, MIN_INERTIA
        spec.compiler.balanceinertia = True
        spec.attach(robot, frame=spec.worldbody.add_frame(), prefix="")
        _equalities(mujoco, spec, mimics, {j.name for j in joints}, notes)
        model = _compile(spec, "robot in its scene")
        data = _at_start(mujoco, model, joints)
        _servos(spec, model, data, mujoco, joints)
        _cameras(mujoco, spec, model, data, robot_bodies, dict(cameras or {}))
        model = _compile(spec, "robot with its servos and cameras")
        xml = spec.to_xml()
        notes.extend(f"MuJoCo: {w.strip()}" for w in said
                     if "empty prefix" not in w)
        return SimModel(xml=xml, joints=[j.name for j in joints],
                        cameras=[model.camera(i).name for i in range(model.ncam)],
                        notes=notes, success=success_regions(mujoco, model))
