"""MAVLink link, private dialect, time sync and telemetry history.

Importing this package selects MAVLink 2 for pymavlink (``MAVLINK20=1``) before any pymavlink
module is loaded; every module here imports pymavlink only after this line has run.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"
