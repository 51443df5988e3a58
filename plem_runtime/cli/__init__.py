"""The commands: ``plem`` (main: validate-description, create-description, the operator tools,
the monitor, security, systemd) and ``plem-launch`` (launch_command, which starts the fork
servers before it imports the rest, launch_run).

May import: every part of the library. Never nodes: components run as their own processes.
"""
