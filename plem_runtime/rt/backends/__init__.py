"""Robot backends: what the RT driver drives. Not the hardware-interface plugins of the
controller manager (those talk to the RT driver); a backend talks to the robot itself.

A backend has four calls, made from the RT loop only::

    connect()                       before the first cycle
    read_state(now) -> BackendState the measured joint state (raises BackendError)
    write_command(position, hold)   the safe command of this cycle; hold=True means brakes on
    disconnect()                    on every exit path

and one optional call, for FREEDRIVE (hand-guiding)::

    set_compliant(on)               True: let the arm be moved by hand (gravity
                                    compensated, no position servo); False: servo again

A backend without ``set_compliant`` refuses FREEDRIVE (the driver says why): a stiff position
servo commanded its own measured position cannot be moved by hand, and one with velocity
feedforward runs away with the hand.

One call may come from another thread: when the RT driver's stop hangs (a call of the loop
never returns), its forced exit calls ``write_command(position, True)`` from its shutdown
guard, at most 0.5 s, before the process exits. A backend that can put the brakes on then
(a separate channel, a lock with a timeout) should; the hardware's own watchdog is left
otherwise.

A simulated arm says so with the class attribute ``simulated = True`` (:func:`simulated`):
only then does the RT driver use its simulator calls (``inject`` for SIM_FAULT, ``restore``
and ``positions`` at a restart, ``state``/``resume_state``, ``request_reset`` for SIM_RESET,
``snapshot`` for SIM_STATE). A real backend's method of the same name (a drive's
``request_reset`` that clears its fault, a ``restore`` of its settings) is never served on
the bus nor called with a simulator's meaning.

Backends register under the entry-point group ``plem.backends``; ``sim`` is the simulated
arm shipped here. A real robot (EtherCAT, a vendor SDK) plugs in the same way::

    [project.entry-points."plem.backends"]
    acme_ethercat = "acme_plem.backend:EthercatBackend"

and is selected with the RT driver parameter ``backend: acme_ethercat``. Its constructor
receives ``(joints, params)``: the launch plan's joints and the backend's own parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence
from plem_runtime.errors import RuntimeFault


class BackendError(RuntimeFault):
    """The backend cannot read or write (communication lost, driver fault)."""


def simulated(backend) -> bool:
    """Whether ``backend`` is a simulated arm (``simulated = True``, never inferred from its
    methods' names)."""
    return getattr(backend, "simulated", False) is True


@dataclass
class BackendState:
    position: list[float]
    velocity: list[float]
    effort: list[float]


class Backend(Protocol):
    def connect(self) -> None: ...

    def read_state(self, now: float) -> BackendState: ...

    def write_command(self, position: Sequence[float], hold: bool) -> None: ...

    def disconnect(self) -> None: ...
