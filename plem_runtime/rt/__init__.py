"""The RT path: the shared-memory layout and its seqlock (shm), the fixed-rate loop timer,
the garbage collector's schedule (collector), the RT driver's cycle (driver), the safety
limiter, the robot modes and the backends.

May import: bus.messages (plain msgspec types), description and the core. Never zenoh: the
1 kHz loop publishes nothing itself (the node's publisher thread does).
"""
