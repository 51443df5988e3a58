"""PLEM Runtime: bring a robot arm up from a description package, over Zenoh.

The library, by part (each part's ``__init__`` says what it owns and may import; the
import-linter contracts in ``pyproject.toml`` hold the code to it), from the top down:

    cli          the ``plem`` and ``plem-launch`` commands and the monitor
    launch       launch files, arguments, resolution into a plan, the supervisor, systemd
    ai, bridge, motion   the AI server's, the bridge's and the planner's logic
    client       the Python API for a robot (RobotClient), over the bus
    control      the controller manager, controllers, hardware interfaces, trajectories
    rt           shared memory, the loop timer, the RT driver's logic, the safety limiter
    bus          Zenoh sessions, the key catalogue, the messages, security profiles
    description  packages: finding, expanding, reading and validating them; scaffolding
    (core)       errors, plan (the launch plan every component reads), plugins, atomicio,
                 supported_dofs, secrets (what counts as one), key_chunks (the rule for a
                 name that becomes a key chunk: robot, controller), percentiles (the one
                 percentile every reported figure uses): imported by every part, importing
                 none

Outside the library: ``nodes/`` (one module per component process, started by the
supervisor), ``configs/`` (the built-in description packages) and ``bringup/`` (the bringups
as launch files: the integrated launcher, deployment profiles, templates).
"""

__version__ = "0.1.0"

#: The Description Package Protocol version this runtime implements. A package declares the
#: version it was written for in PLEM_COMPAT_VERSION; see plem_runtime.description.compat.
PROTOCOL_VERSION = "1.0.0"
