"""The bridge: rosbridge v2 (JSON over WebSocket) for clients that do not speak Zenoh, such as
roslib in a browser and roslibpy in Python, plus the robot dashboard on the same port.

Its topics, services and action are the catalogue's (:mod:`plem_runtime.ros2.topics`, the
README's topic and service tables): ``/<robot>/joint_states``,
``/<robot>/<controller>/follow_joint_trajectory``, ``/<robot>/set_mode``, ``/rosapi/...``
(a leading ``/`` is optional; names are echoed back exactly as the client wrote them).

The same port serves the dashboard (``/``) and its 3D view's files (``web_files``: the
vendored three.js and urdf-loader under ``web/``, and the meshes the robot description names).

Everything a client sends is typed first (:mod:`plem_runtime.ros2.ros_messages`: the op
envelopes and the ROS messages, through msgspec): a wrong field gets a status message at
level error, and the connection lives. :mod:`plem_runtime.ros2.conversions` maps the typed
messages to the runtime's and back; the server (``server``) runs the protocol.

May import: client, ros2, bus, description and the core. The process is ``nodes/bridge.py``.
"""
