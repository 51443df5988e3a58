"""The bringups as data, in the launch-file format users write (``plem_runtime.launch``):

- ``plem_launch.py``: the integrated launcher, what ``plem-launch`` runs with no launch file.
  Its component list is the component registry: every component, its order, its
  dependencies and its restart policy.
- ``profiles/<name>.launch.py``: deployments a user would otherwise write by hand
  (``plem-launch <name>``; ``plem_runtime.launch.profile(name)`` in a launch file).
- ``templates/``: what ``plem create-description`` and ``plem systemd generate`` write.

Found through :func:`plem_runtime.resources.resource_dir`; nothing here is imported as code
by the library.
"""

PLEM_RESOURCES = "bringup"
