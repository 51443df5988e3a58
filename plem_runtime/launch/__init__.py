"""Bringing a robot up: launch files (launch_file, the public ``Bringup``), the component
registry (components, read from ``bringup/plem_launch.py``), ``plem-launch`` arguments,
resolution into a plan (resolve), the launch folder, the supervisor and its restart policy,
sd_notify, systemd units, and the process side of every node (node_runtime).

May import: ai, bridge, motion, client, control, rt, bus, description and the core. Never
nodes: the supervisor starts them as processes, by module name.

A launch file imports its one name from here::

    from plem_runtime.launch import Bringup
"""

from plem_runtime.launch.launch_file import Bringup, load_launch_file

__all__ = ["Bringup", "load_launch_file"]
