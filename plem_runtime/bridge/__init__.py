"""The bridge: rosbridge v2 (JSON over WebSocket) for clients that do not speak Zenoh, such as
roslib in a browser and roslibpy in Python, plus the robot dashboard on the same port.

Topics are the catalogue's (:mod:`plem_runtime.ros2.topics`, the README's topic table):
``/<robot>/joint_states``, ``/<robot>/<controller>/joint_trajectory`` (publish), ``/tf``, ...
Services and the action (``<robot>`` is the robot name; a leading ``/`` is optional; names
are echoed back exactly as the client wrote them):

=========================================================  ====================================  ===========================================
name                                                       type                                  maps to
=========================================================  ====================================  ===========================================
``/<robot>/<controller>/follow_joint_trajectory``          control_msgs/action/FollowJoint...    the controller's goal/feedback/result/cancel
``/<robot>/controller_manager/list_controllers``           controller_manager_msgs/srv/List...   its queryable
``/<robot>/controller_manager/switch_controller``          controller_manager_msgs/srv/Switch... its queryable
``/<robot>/controller_manager/list_hardware_interfaces``   controller_manager_msgs/srv/List...   its queryable
``/<robot>/set_mode``                                      plem_msgs/srv/SetMode                 ``plem/<robot>/rt_driver/set_mode``
``/<robot>/joint_limits``                                  plem_msgs/srv/JointLimits             the launch plan's joints (for UIs)
``/<robot>/planner/{plan,execute,ik,fk,named_states}``     plem_msgs/srv/...                     the planner's queryables, when it runs
``/rosapi/{topics,services,topic_type,service_type,...}``  rosapi/srv/...                        answered by the bridge itself
=========================================================  ====================================  ===========================================

The same port serves the dashboard (``/``) and its 3D view's files (``web_files``: the
vendored three.js and urdf-loader under ``web/``, and the meshes the robot description names).

Everything a client sends is typed first (:mod:`plem_runtime.ros2.ros_messages`: the op
envelopes and the ROS messages, through msgspec): a wrong field gets a status message at
level error, and the connection lives. :mod:`plem_runtime.ros2.conversions` maps the typed
messages to the runtime's and back; the server (``server``) runs the protocol.

May import: client, ros2, bus, description and the core. The process is ``nodes/bridge.py``.
"""
