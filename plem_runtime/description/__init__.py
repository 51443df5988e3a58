"""Description packages: the package path, discovery, xacro, URDF, SRDF, joint limits, the
package's YAML files, the validator's findings, and the scaffold of new packages.

May import: the core modules (errors, plan, plugins, atomicio, supported_dofs). Never zenoh,
subprocess, another part or a process: validating a package starts nothing.
"""
