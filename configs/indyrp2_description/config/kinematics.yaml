# kinematics.yaml: the IK solver of each SRDF group (MoveIt's format).
# Spec rule: optional; groups match the SRDF groups. KDL maps to the built-in numerical solver.
# Typical edits: kinematics_solver_timeout (s), the restarts' budget, for hard-to-reach poses
# (kinematics_solver_attempts is accepted and not used, as in MoveIt: the first solution wins).
arm:
  kinematics_solver: kdl_kinematics_plugin/KDLKinematicsPlugin
  kinematics_solver_search_resolution: 0.005
  kinematics_solver_timeout: 0.05
  kinematics_solver_attempts: 3
