"""What every mobile base driver offers the daemon: velocity, odometry, status, stop.

The ARCOS (Pioneer) and B12 drivers both implement `BaseDriver`, so the control loop, the Zenoh
state and the commands are the same whatever base is fitted. Everything here is SI: metres,
radians, seconds, volts.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field

from drivers.link import LinkState


@dataclass(frozen=True, slots=True)
class BaseState:
    """One status report from the base, already in SI units and the odometry frame."""

    t: float  # clock time the report arrived [s]
    x: float  # odometry position [m], starts at 0 on connection
    y: float  # [m]
    heading: float  # odometry heading [rad], counter-clockwise, unwrapped to (-pi, pi]
    v: float  # measured forward velocity [m/s]
    omega: float  # measured rotational velocity [rad/s], counter-clockwise
    battery_v: float  # [V]
    motors_enabled: bool
    stalled: bool  # any wheel stalled (contact)
    bumpers: int = 0  # raw bumper bits, 0 = none pressed
    sonar: tuple[float | None, ...] = field(default_factory=tuple)  # latest range per disc [m]
    # the discs this report measured (a Pioneer's SIP brings a few; the others in `sonar` are
    # older, from where the robot was then); None: all of them
    sonar_new: tuple[int, ...] | None = None
    estop: bool = False


StateCallback = Callable[[BaseState], None]


class BaseDriver(abc.ABC):
    """A mobile base behind a serial link.

    The driver owns the link and its reconnection; it calls every subscriber on the loop thread
    for each status report (the control loop locks itself to those). Motion commands are
    non-blocking: they write at most a few packets and return.
    """

    kind: str = "base"

    def __init__(self) -> None:
        self._subscribers: list[StateCallback] = []
        self._link_listeners: list[Callable[[LinkState], None]] = []
        self.link_state = LinkState.DISCONNECTED
        self.last_state: BaseState | None = None

    def subscribe(self, callback: StateCallback) -> None:
        """Call `callback(state)` on every status report."""
        self._subscribers.append(callback)

    def on_link_state(self, callback: Callable[[LinkState], None]) -> None:
        """Call `callback(state)` whenever the link state changes."""
        self._link_listeners.append(callback)

    def _publish(self, state: BaseState) -> None:
        self.last_state = state
        for cb in self._subscribers:
            cb(state)

    def _set_link_state(self, state: LinkState) -> None:
        if state is self.link_state:
            return
        self.link_state = state
        for cb in self._link_listeners:
            cb(state)

    @property
    def sip_period(self) -> float:
        """Nominal period of status reports [s]."""
        return 0.1

    @property
    def coast_time(self) -> float:
        """How long the base keeps driving on its last command when commands stop coming [s]: its own
        watchdog. A dead link cannot stop it sooner, so the control loop keeps the speed low enough to
        stop in the free room left even after coasting this long."""
        return 0.0

    @property
    def sonar_poses(self) -> list[tuple[float, float, float]]:
        """Robot-frame pose (x [m], y [m], heading [rad]) of each range sensor in BaseState.sonar."""
        return []

    @abc.abstractmethod
    async def run(self) -> None:
        """Connect, keep the link alive and reconnect with backoff until cancelled."""

    @abc.abstractmethod
    def drive(self, v: float, omega: float) -> None:
        """Command forward velocity [m/s] and rotational velocity [rad/s]; called every cycle."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Decelerate to zero at once (safety stop); motors stay powered."""

    @abc.abstractmethod
    def enable_motors(self, on: bool) -> None:
        """Power or unpower the drive motors."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop motion, disable motors, close the connection cleanly; idempotent."""
