"""The built-in robots shipped in ``configs/``: Neuromeka's Indy7 v2, Indy12 v2, IndyRP2 and
IndyRP2 v2, and ``wim_description`` (the default robot: an Indy7 v2).

Figures from Neuromeka's public indy-ros2 description: joint origins, position limits
(+-175 deg, +-215 deg on joint5 of Indy7 and Indy12), velocity and effort limits, home poses.
Neuromeka publishes no acceleration or jerk limits: the packages carry this project's
conservative defaults (2 x max velocity per second, 10 x that per second for jerk) and say so.
Geometry is simple cylinders, not the vendor meshes.

The files in ``configs/`` are rendered from these specs; regenerate them after a change with::

    python -m plem_runtime.description.builtin_robots configs

(``tests/test_builtin_robots.py`` fails when the committed files and the specs differ.)
"""

from __future__ import annotations

import sys
from pathlib import Path

from plem_runtime.description.scaffold import DEG, ArmSpec, JointSpec, render

PI = 3.141592653589793
H = PI / 2

_ORIGINS = {
    "indy7_v2": [((0, 0, .0775), (0, 0, 0)), ((0, -.109, .222), (H, 0, 0)),
                 ((0, .45, -.0305), (0, 0, PI)), ((0, -.267, -.075), (-H, 0, PI)),
                 ((0, -.114, .0835), (H, 0, 0)), ((0, .052, .085), (-H, 0, 0))],
    "indy12_v2": [((0, 0, .083), (0, 0, 0)), ((0, -.137, .2675), (H, -H, 0)),
                  ((.652, 0, -.0205), (0, 0, H)), ((0, -.21, -.10595), (-H, 0, PI)),
                  ((0, -.1305, .3628), (-H, 0, PI)), ((0, -.075, .08), (-H, 0, PI))],
    "indyrp2": [((0, 0, .0772), (0, 0, 0)), ((0, -.1093, .2228), (H, H, 0)),
                ((-.384, 0, .0847), (-H, 0, H)), ((0, .1153, .0655), (H, H, 0)),
                ((-.2665, 0, -.0747), (-H, 0, H)), ((0, -.1143, .0835), (H, H, 0)),
                ((-.168, 0, .0687), (-H, 0, H))],
    "indyrp2_v2": [((0, 0, .0775), (0, 0, 0)), ((0, -.109, .222), (H, 0, 0)),
                   ((0, .361, .0845), (-H, 0, 0)), ((0, .1153, .0885), (-H, 0, PI)),
                   ((0, -.267, -.075), (-H, 0, PI)), ((0, -.114, .0835), (H, 0, 0)),
                   ((0, .052, .085), (-H, 0, 0))],
}
_VELOCITY_DEG = {
    "indy7_v2": [150, 150, 150, 180, 180, 180],
    "indy12_v2": [120, 120, 120, 150, 150, 150],
    "indyrp2": [150, 150, 150, 150, 180, 180, 180],
    "indyrp2_v2": [150, 150, 150, 150, 180, 180, 180],
}
_EFFORT = [431.97, 431.97, 197.23, 79.79, 79.79, 79.79, 79.79]
_HOME6 = (0.0, 0.0, -1.57, 0.0, -1.57, 0.0)
_HOME7 = (0.0, 0.0, 0.0, -1.57, 0.0, -1.57, 0.0)
_TITLES = {"indy7_v2": "Neuromeka Indy7 v2", "indy12_v2": "Neuromeka Indy12 v2",
           "indyrp2": "Neuromeka IndyRP2", "indyrp2_v2": "Neuromeka IndyRP2 v2"}

#: The legacy robot_type:= values (spec, Backward Compatibility).
ROBOT_TYPES = tuple(_ORIGINS)
DEFAULT_PACKAGE = "wim_description"


def arm_spec(robot_type: str, *, robot: str | None = None, package: str | None = None
             ) -> ArmSpec:
    origins = _ORIGINS[robot_type]
    dof = len(origins)
    joints = []
    for i, (xyz, rpy) in enumerate(origins):
        wide = i == 5 and robot_type in ("indy7_v2", "indy12_v2")
        lim = (215 if wide else 175) * DEG
        vel = _VELOCITY_DEG[robot_type][i] * DEG
        acc = round(2 * vel, 4)
        joints.append(JointSpec(
            xyz=tuple(float(v) for v in xyz), rpy=tuple(float(v) for v in rpy),
            lower=-lim, upper=lim, velocity=vel, effort=_EFFORT[i],
            acceleration=acc, jerk=round(10 * acc, 3)))
    robot = robot or robot_type
    title = _TITLES[robot_type]
    return ArmSpec(
        robot=robot, package=package or f"{robot_type}_description", joints=tuple(joints),
        joint_names=tuple(f"joint{i}" for i in range(dof)),
        link_names=tuple(f"link{i}" for i in range(dof + 1)),
        home=_HOME6 if dof == 6 else _HOME7,
        radius=0.06 if robot_type == "indy12_v2" else 0.05,
        description=f"{title} (simplified geometry) for PLEM Runtime"
                    + (" - the default robot" if robot != robot_type else ""),
        limits_source="Neuromeka indy-ros2 (position, velocity, effort)",
    )


def builtin_specs() -> dict[str, ArmSpec]:
    """Package name -> spec, for every built-in package."""
    specs = {f"{t}_description": arm_spec(t) for t in ROBOT_TYPES}
    specs[DEFAULT_PACKAGE] = arm_spec("indy7_v2", robot="wim", package=DEFAULT_PACKAGE)
    return specs


def write(root: Path) -> list[Path]:
    written = []
    for package, spec in builtin_specs().items():
        for rel, text in render(spec).items():
            path = root / package / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            written.append(path)
    return written


if __name__ == "__main__":
    out = write(Path(sys.argv[1] if len(sys.argv) > 1 else "configs"))
    print(f"wrote {len(out)} files")
