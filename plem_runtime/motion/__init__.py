"""MoveIt's place: the planner (named states, joint and pose goals), numerical IK and
collision checking; and robot_state_publisher's computation (robot_state: the URDF's joints
as transforms).

May import: client, control, rt, bus, description and the core.
"""
