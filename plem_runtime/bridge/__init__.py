"""The bridge: rosbridge v2 (JSON over WebSocket) for clients that do not speak Zenoh, such as
roslib in a browser and roslibpy in Python, plus the robot dashboard on the same port.

ROS-style names and what they map to (``<robot>`` is the robot name; a leading ``/`` is
optional; names are echoed back exactly as the client wrote them):

=========================================================  ====================================  ===========================================
name                                                       type                                  maps to
=========================================================  ====================================  ===========================================
``/<robot>/joint_states``                                  sensor_msgs/msg/JointState            ``plem/<robot>/joint_states``
``/<robot>/robot_state``                                   plem_msgs/msg/RobotState              ``plem/<robot>/robot_state``
``/<robot>/diagnostics/rt_driver``                         plem_msgs/msg/LoopStats               ``plem/<robot>/diagnostics/rt_driver``
``/<robot>/supervisor/status``                             plem_msgs/msg/SupervisorStatus        ``plem/<robot>/supervisor/status``
``/<robot>/robot_mode_command`` (publish)                  plem_msgs/msg/ModeCommand             the RT driver's set_mode queryable
``/<robot>/<controller>/joint_trajectory`` (publish)       trajectory_msgs/msg/JointTrajectory   a goal to the controller (a refusal: status)
``/<robot>/<controller>/controller_state``                 control_msgs/msg/JointTrajectory...   a goal's feedback, while one runs
``/<robot>/planner/goal``                                  sensor_msgs/msg/JointState            ``plem/<robot>/planner/goal``
``/<robot>/<controller>/follow_joint_trajectory``          control_msgs/action/FollowJoint...    the controller's goal/feedback/result/cancel
``/<robot>/controller_manager/list_controllers``           controller_manager_msgs/srv/List...   its queryable
``/<robot>/controller_manager/switch_controller``          controller_manager_msgs/srv/Switch... its queryable
``/<robot>/controller_manager/list_hardware_interfaces``   controller_manager_msgs/srv/List...   its queryable
``/<robot>/set_mode``                                      plem_msgs/srv/SetMode                 ``plem/<robot>/rt_driver/set_mode``
``/<robot>/joint_limits``                                  plem_msgs/srv/JointLimits             the launch plan's joints (for UIs)
``/<robot>/planner/{plan,execute,ik,fk,named_states}``     plem_msgs/srv/...                     the planner's queryables, when it runs
``/robot_description`` (latched)                           std_msgs/msg/String                   ``plem/<robot>/robot_description``
``/tf``                                                    tf2_msgs/msg/TFMessage                ``plem/<robot>/tf``
``/tf_static`` (latched)                                   tf2_msgs/msg/TFMessage                ``plem/<robot>/tf_static``
``/rosapi/{topics,services,topic_type,service_type,...}``  rosapi/srv/...                        answered by the bridge itself
=========================================================  ====================================  ===========================================

The same port serves the dashboard (``/``) and its 3D view's files (``web_files``: the
vendored three.js and urdf-loader under ``web/``, and the meshes the robot description names).

Everything a client sends is typed first (``ros_messages``: the op envelopes and the ROS
messages, through msgspec): a wrong field gets a status message at level error, and the
connection lives. ``conversions`` maps the typed messages to the runtime's and back; the
server (``server``) runs the protocol.

May import: client, bus, description and the core. The process is ``nodes/bridge.py``.
"""
