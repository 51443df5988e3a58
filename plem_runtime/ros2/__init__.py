"""The ROS2 face of the runtime: the topic catalogue (:mod:`.topics`: each ROS2 topic a key
appears as, its type and its conversion), the ROS2 message shapes and their conversions to
the runtime's messages and back (:mod:`.conversions`), and what a rosbridge client may send,
as types (:mod:`.ros_messages`). The bridge, ``plem record``, ``plem play`` and the replay
policy read them.

May import: bus and the core.
"""
