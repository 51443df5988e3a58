"""ros2_control's place: the controller manager, the joint trajectory controller, the
hardware interfaces (the RT driver's shared memory, mock hardware, plugins) and trajectories.

May import: rt (the shared-memory layout, the stopped velocity), bus, description and the
core.
"""
