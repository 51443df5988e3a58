# joint_limits.yaml: the safety limits of every actuated joint (rad, rad/s, rad/s^2,
# rad/s^3, Nm). Spec rule: an entry per URDF joint, no extras, all limits positive,
# min_position < max_position. The RT driver never lets a command pass these.
# Source: Neuromeka indy-ros2 (position, velocity, effort).
# max_acceleration and max_jerk are PLEM Runtime's conservative defaults, not vendor
# figures: max_acceleration = 2 x max_velocity, max_jerk = 10 x max_acceleration.
# Typical edits: tighten velocities and accelerations for a first bring-up.
joint_limits:
  joint0:
    has_position_limits: true
    min_position: -3.054326   # -175 deg
    max_position: 3.054326   # 175 deg
    has_velocity_limits: true
    max_velocity: 2.617994   # 150 deg/s
    has_acceleration_limits: true
    max_acceleration: 5.236
    has_jerk_limits: true
    max_jerk: 52.36
    has_effort_limits: true
    max_effort: 431.97
  joint1:
    has_position_limits: true
    min_position: -3.054326   # -175 deg
    max_position: 3.054326   # 175 deg
    has_velocity_limits: true
    max_velocity: 2.617994   # 150 deg/s
    has_acceleration_limits: true
    max_acceleration: 5.236
    has_jerk_limits: true
    max_jerk: 52.36
    has_effort_limits: true
    max_effort: 431.97
  joint2:
    has_position_limits: true
    min_position: -3.054326   # -175 deg
    max_position: 3.054326   # 175 deg
    has_velocity_limits: true
    max_velocity: 2.617994   # 150 deg/s
    has_acceleration_limits: true
    max_acceleration: 5.236
    has_jerk_limits: true
    max_jerk: 52.36
    has_effort_limits: true
    max_effort: 197.23
  joint3:
    has_position_limits: true
    min_position: -3.054326   # -175 deg
    max_position: 3.054326   # 175 deg
    has_velocity_limits: true
    max_velocity: 3.141593   # 180 deg/s
    has_acceleration_limits: true
    max_acceleration: 6.2832
    has_jerk_limits: true
    max_jerk: 62.832
    has_effort_limits: true
    max_effort: 79.79
  joint4:
    has_position_limits: true
    min_position: -3.054326   # -175 deg
    max_position: 3.054326   # 175 deg
    has_velocity_limits: true
    max_velocity: 3.141593   # 180 deg/s
    has_acceleration_limits: true
    max_acceleration: 6.2832
    has_jerk_limits: true
    max_jerk: 62.832
    has_effort_limits: true
    max_effort: 79.79
  joint5:
    has_position_limits: true
    min_position: -3.752458   # -215 deg
    max_position: 3.752458   # 215 deg
    has_velocity_limits: true
    max_velocity: 3.141593   # 180 deg/s
    has_acceleration_limits: true
    max_acceleration: 6.2832
    has_jerk_limits: true
    max_jerk: 62.832
    has_effort_limits: true
    max_effort: 79.79
