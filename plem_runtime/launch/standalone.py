"""A launch plan built in memory for a node run on its own (tests, bring-up debugging)::

    python -m nodes.rt_driver --package wim_description --connect tcp/127.0.0.1:7447

It resolves and validates the package exactly as ``plem-launch`` does, but writes nothing:
there is no launch folder, and only the named component is enabled.
"""

from __future__ import annotations

from plem_runtime import key_chunks
from plem_runtime.bus.session import DEFAULT_ROUTER
from plem_runtime.description.loader import load
from plem_runtime.plan import ComponentPlan, LaunchPlan, ZenohPlan
from plem_runtime.launch.description_to_plan import hardware_from, joints_from


def plan_for(package: str, *, robot_name: str | None, connect: list[str] | None,
             component: str, params: dict) -> LaunchPlan:
    if robot_name is not None:
        key_chunks.check(robot_name, "robot name", arg="--robot ", how="Give --robot <letters, digits and '_'>")
    description, _warnings = load(package)
    return LaunchPlan(
        robot_name=key_chunks.check(robot_name or description.robot_name, "robot name",
                                    how="Give --robot <letters, digits and '_'>"),
        package=description.package.name, package_path=str(description.package.path),
        urdf_file=str(description.files.urdf),
        srdf_file=str(description.files.srdf) if description.files.srdf else None,
        dof=description.model.dof, joints=joints_from(description),
        hardware=hardware_from(description),
        controllers_file=str(description.files.controllers) if description.files.controllers
        else None,
        kinematics_file=str(description.files.kinematics) if description.files.kinematics
        else None,
        components={component: ComponentPlan(name=component, enabled=True,
                                             reason="standalone run", params=params)},
        zenoh=ZenohPlan(connect=connect or [DEFAULT_ROUTER]),
    )
