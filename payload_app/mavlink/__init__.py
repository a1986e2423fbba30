"""MAVLink link, private dialect, time sync and telemetry history.

Modules, by what they do:

* :mod:`.dialect` - ``load_dialect(name)``: pymavlink dialect modules; our private XML
  (``dialects/payload_app.xml``: common.xml + PAYLOAD_TRACK_REPORT, PAYLOAD_HEALTH) is generated
  with mavgen on first use into a cache keyed by its hash.
* :mod:`.urls` - ``parse_url``: udpin/udpout/tcp/serial connection URLs.
* :mod:`.link` - ``MavlinkLink``: the async link (heartbeats per component, dispatch, tx queue,
  autopilot watch, COMMAND_LONG, message rates, signing, tlog), built from
  :mod:`.transport`, :mod:`.parser`, :mod:`.dispatch`, :mod:`.commands`, :mod:`.signing`,
  :mod:`.tlog`, :mod:`.reboot` and :mod:`.health`.
* :mod:`.timesync` - ``TimeSync``: TIMESYNC exchange, PX4's filter (:mod:`.timesync_filter`),
  boot <-> monotonic <-> UTC mapping.
* :mod:`.telemetry` - ``TelemetryHistory.state_at(t_boot_ms) -> VehicleState`` over
  :mod:`.series` ring buffers.
* :mod:`.bench`, :mod:`.cli` - benchmark and ``payload-app mavlink inspect``.

Importing this package selects MAVLink 2 for pymavlink (``MAVLINK20=1``) before any pymavlink
module is loaded; every module here imports pymavlink only after this line has run.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
