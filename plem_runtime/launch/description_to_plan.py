"""A loaded description, as the launch plan's joints (effective limits, start positions) and
hardware (its <ros2_control> blocks): what resolve and a standalone node run put in a plan."""

from __future__ import annotations

from plem_runtime.plan import HardwarePlan, InterfacePlan, JointPlan

def joints_from(description) -> list[JointPlan]:
    """The plan's joints from a loaded Description: limits, and the SRDF home as start."""
    home = {}
    if description.srdf is not None:
        for state in description.srdf.group_states:
            if state.name == "home":
                home.update(state.values)
    out = []
    for name in description.model.actuated:
        lim = description.limits[name]
        initial = home.get(name, 0.0)
        if lim.min_position is not None:
            initial = min(max(initial, lim.min_position), lim.max_position)
        out.append(JointPlan(
            name=name, type=description.model.joints[name].type,
            min_position=lim.min_position, max_position=lim.max_position,
            max_velocity=lim.max_velocity, max_acceleration=lim.max_acceleration,
            max_jerk=lim.max_jerk, max_effort=lim.max_effort, initial=initial,
            sources=dict(lim.sources)))
    return out


def hardware_from(description) -> list[HardwarePlan]:
    out = []
    for block in description.model.ros2_control:
        joints = []
        for j in block.joints:
            initial = {}
            for itf in j.state_interfaces:
                raw = itf.params.get("initial_value")
                if raw is not None:
                    try:
                        initial[itf.name] = float(raw)
                    except ValueError:
                        pass
            joints.append(InterfacePlan(name=j.name, command_interfaces=j.command_names(),
                                        state_interfaces=j.state_names(),
                                        initial_values=initial))
        out.append(HardwarePlan(name=block.name, plugin=block.plugin or "", params=block.params,
                                joints=joints))
    return out
