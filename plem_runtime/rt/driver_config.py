"""The RT driver's parameters (``rt_driver`` in a launch file's ``parameters``): one typed
config, every field with its unit and safety meaning, checked on load by
:func:`plem_runtime.plan.load_config`."""

from __future__ import annotations

import math
from typing import Any, Literal

import msgspec

class RtDriverConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of ``rt_driver``."""

    rate: float = 1000.0  # Hz, the loop rate
    #: auto: spin (adaptive) at SCHED_FIFO only on a pinned CPU (``cpu``), sleep at
    #: SCHED_FIFO on a shared one, spin adaptively without SCHED_FIFO
    #: (plem_runtime.rt.loop_timer.choose_timing); hybrid: sleep, then spin spin_us;
    #: adaptive: spin as long as the measured wake-up lateness needs, at most spin_us
    timing: Literal["auto", "adaptive", "hybrid", "sleep"] = "auto"
    spin_us: float = 150.0  # us spun before each deadline (hybrid), the ceiling (adaptive)
    watchdog_ms: float = 50.0  # ms without controller heartbeat or new command -> stop & hold
    joint_states_hz: float = 100.0  # Hz, joint_states publication (<= rate)
    robot_state_hz: float = 10.0  # Hz, robot_state publication (also sent on every change)
    diagnostics_hz: float = 1.0  # Hz, loop statistics
    sim_state_hz: float = 30.0  # Hz, the simulated state (simulator:=mujoco), for cameras
    backend: str = "sim"  # entry point in plem.backends
    backend_params: dict[str, Any] = {}
    sched_priority: int = 80  # SCHED_FIFO priority when permitted; 0 = do not ask
    cpu: int | None = None  # pin the loop thread to this CPU
    lock_memory: bool = True  # mlockall when permitted
    following_error: float = 0.3  # rad; further from the command than this ...
    following_error_ms: float = 100.0  # ... for this long -> FAULT
    encoder_jump: float = 0.05  # rad beyond what a joint can move between two reads -> FAULT
    switch_interval_us: float = 200.0  # sys.setswitchinterval: GIL hand-over for the loop
    #: "manual": freeze start-up objects and run the cyclic collector from the loop, between
    #: cycles (every generation, on CPython's schedule: plem_runtime.rt.collector);
    #: "auto": Python's default (a pass can land inside a cycle).
    gc: Literal["manual", "auto"] = "manual"
    #: Benchmarks: write every period error (us, float32, at most 10 min of cycles) here at
    #: exit. None: off.
    period_log: str | None = None

    def check(self) -> None:
        if not 1.0 <= self.rate <= 10000.0:
            raise ValueError(f"rate {self.rate} Hz is outside 1..10000")
        if not 0 < self.joint_states_hz <= self.rate:
            raise ValueError(f"joint_states_hz {self.joint_states_hz} must be in (0, rate]")
        if self.watchdog_ms <= 1000.0 / self.rate:
            raise ValueError(f"watchdog_ms {self.watchdog_ms} must exceed one cycle")
        for name in ("robot_state_hz", "diagnostics_hz", "sim_state_hz", "following_error",
                     "following_error_ms", "encoder_jump", "switch_interval_us"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value}")
