"""The bus: Zenoh sessions (session), the key catalogue every node and tool uses (keys), the
typed messages (messages) and the security profiles (security).

May import: description and the core. Only ``session`` imports zenoh; keys and messages stay
importable without it.
"""
