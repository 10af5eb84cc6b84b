"""What a sensor source gives the console: the latest joint state and the link's health.

The serial reader (console.sensors.reader) is the source live and in a
replay; the stepped tests give their own. Any thread may take these
snapshots at any time.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

from console.core.sensing import JointState
from console.sensors.wire import LinkCounters


@dataclass(frozen=True)
class SensorReading:
    """The latest joint state and how old it is at the moment it was taken."""

    joints: JointState
    received_s: float  # the source's clock when the frame arrived
    age_s: float


class LinkState(StrEnum):
    CONNECTING = "connecting"
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"  # with the reason; the reader reconnects with backoff
    STOPPED = "reader stopped"  # the reader's thread ended (a bug): with the reason


@dataclass(frozen=True)
class LinkHealth:
    """The sensor link as the panel shows it."""

    url: str
    state: LinkState
    reason: str | None  # why it is disconnected or stopped
    rate_hz: float  # accepted frames per second over the last RATE_WINDOW_S
    last_frame_age_s: float | None  # None before the first frame
    counters: LinkCounters
    reconnects: int

    @property
    def connected(self) -> bool:
        return self.state is LinkState.CONNECTED

    def __str__(self) -> str:
        """As the panel and the log say it: "disconnected: <why>", "connected", ..."""
        return self.state if self.reason is None else f"{self.state}: {self.reason}"


class SensorSource(Protocol):
    """The robot's sensor stream as the console's tick takes it."""

    def latest(self) -> SensorReading | None:
        """The newest reading, aged to now; None before the first."""

    def reading_at(self, time_s: float) -> SensorReading | None:
        """The reading that arrived nearest ``time_s`` (the source's clock) among the last few
        seconds' (a camera image is worked out with the joints of its moment, not of later),
        its ``age_s`` then ``time_s`` less its arrival (negative: it came after); None before
        the first."""

    def health(self) -> LinkHealth: ...

    def wait_for_reading(self, after: int, timeout_s: float) -> int:
        """Block until more than ``after`` readings have come, or ``timeout_s`` passes; the count
        now (a consumer slower than the link skips to the newest reading: no backlog)."""

    def restart_counts(self) -> None:
        """The stream starts afresh (a replay's seek or loop): its counts from zero."""

    def arrivals_after(self, after: int, upto: int | None = None) -> list[float]:
        """When each reading after the first ``after`` (up to the first ``upto``) arrived, oldest
        first (the skipped ones too, as far back as the source keeps them)."""
