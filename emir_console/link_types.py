"""What a link reports about itself: plain data, for snapshots, the UI and logs.

Pure (no serial, no threads), so that a snapshot is plain data; ``link.py``
produces these and re-exports them.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass


class LinkState(enum.StrEnum):
    """Where a link is in its life."""

    CONNECTING = "connecting"
    CONNECTED = "connected"
    RECONNECTING = "reconnecting"
    CLOSED = "closed"


@dataclass(frozen=True, slots=True)
class LinkStats:
    """A consistent snapshot of one link's health, for the UI and logs."""

    name: str
    url: str
    state: LinkState
    packets_per_s: float
    frames_ok: int
    bytes_rx: int
    bytes_tx: int
    bad_frames: Mapping[str, int]
    """Dropped frames by reason (see :class:`~emir_console.protocol.Reason`)."""
    last_error: str | None
    """The last link fault (open, read or write failure, silence)."""
    last_frame_error: str | None
    """Why the last bad frame was dropped."""
    reconnects: int
    telemetry_age_s: float | None
    """Seconds since the last status packet; None if none ever came."""
    tx_dropped: int
    """Packets not sent because the link was down."""
    checksum_suspect: bool = False
    """Every packet fails the checksum while framing is fine: firmware may use another rule."""

    @property
    def connected(self) -> bool:
        return self.state is LinkState.CONNECTED

    @property
    def bad_total(self) -> int:
        return sum(self.bad_frames.values())
