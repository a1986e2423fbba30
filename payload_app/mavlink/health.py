"""Link health snapshot and autopilot connection events (frozen values)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum


@dataclass(frozen=True)
class LinkHealth:
    """State of a :class:`~payload_app.mavlink.link.MavlinkLink` at one instant.

    ``autopilot_sysid`` is None until an autopilot HEARTBEAT was seen; ``since_heartbeat_s`` is
    the local (monotonic) time since the last one. ``system_id`` is the id we send with.
    Counters are totals since the link started.
    """

    url: str
    system_id: int
    autopilot_sysid: int | None
    connected: bool
    since_heartbeat_s: float | None
    rx_packets: int
    tx_packets: int
    rx_bytes: int
    tx_bytes: int
    bad_crc: int
    garbage_bytes: int
    truncated: int
    unknown_ids: int
    unknown_dropped: int
    """Unknown-id packets dropped because signing is on (never tlogged or dispatched)."""
    unsigned_dropped: int
    bad_signature: int
    misaddressed: int
    other_system_rx: int
    tx_dropped: int
    """Tx queue overflow plus packets dropped on a full OS send buffer (TCP peer not reading)."""
    rx_rejected_peers: int
    """Datagrams dropped unparsed: sender outside ``allowed_peers`` (udpin) or not the remote (udpout)."""
    rx_overflows: int
    """Datagrams the kernel dropped before we read them (UDP receive buffer full: a starved host
    under a flood); 0 for TCP and serial links."""
    tx_failed: int
    callback_errors: int
    autopilot_losses: int
    autopilot_reboots: int
    signing: bool
    signing_suspended: bool
    """Signing is configured but no plausible time is known yet: packets go out unsigned."""
    unsigned_sent: int
    tlog_rotations: int


class AutopilotState(str, Enum):
    """What happened to the autopilot connection."""

    FOUND = "found"
    """First heartbeat of the autopilot (its system id is now known)."""
    LOST = "lost"
    """No heartbeat for ``autopilot_timeout_s``."""
    RECOVERED = "recovered"
    """Heartbeats are back after a loss."""
    REBOOTED = "rebooted"
    """The autopilot's boot clock went backwards: its time and histories restart."""


@dataclass(frozen=True)
class AutopilotEvent:
    """One autopilot connection event; ``t_mono_ns`` is the local monotonic time it was seen."""

    state: AutopilotState
    sysid: int
    t_mono_ns: int
