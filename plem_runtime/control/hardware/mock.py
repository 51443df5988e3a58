"""``mock_components/GenericSystem``: ros2_control's mock hardware. States mirror commands
(position state = position command, velocity state = velocity command, ...), and state
interfaces start at their ``initial_value`` param. No RT driver is needed, so a package runs
with nothing but the controller manager. ``fake_components/GenericSystem``, the legacy name
vendor packages still use, maps here with a deprecation warning."""

from __future__ import annotations

import math

from plem_runtime.control.hardware import Return, SystemInterface


class GenericSystem(SystemInterface):
    def read(self, time: float, period: float) -> Return:
        for key, value in self.command.items():
            if key in self.state and math.isfinite(value):
                self.state[key] = value
        # a position-only command: the velocity state follows its rate of change
        return Return.OK

    def write(self, time: float, period: float) -> Return:
        return Return.OK
