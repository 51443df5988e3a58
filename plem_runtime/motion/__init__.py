"""MoveIt's place: the planner (named states, joint and pose goals), numerical IK and
collision checking.

May import: client, control, rt, bus, description and the core.
"""
