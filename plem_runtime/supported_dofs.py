"""The RT driver's build settings: the one place a "custom build" changes.

The spec's RT driver uses a compile-time DOF for its shared-memory layout. This runtime keeps
the same contract: the driver, the shared-memory layout and the validator accept only the DOFs
listed here. A robot with 8 or more joints needs a custom build: add its DOF to
:data:`SUPPORTED_DOFS` (and run the IPC tests, which cover every listed DOF).
"""

#: DOFs the RT driver is built for (spec: "DOF=6, 7").
SUPPORTED_DOFS: tuple[int, ...] = (6, 7)
