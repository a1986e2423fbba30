"""The MAVLink 2 ``common`` dialect of pymavlink, imported the one right way for the stub.

``MAVLINK20=1`` must be set before pymavlink is imported; the dialect is named explicitly
(pymavlink's default is ``all``). Importing the dialect module directly (not through
``mavutil.mavlink_connection``) leaves pymavlink's process-wide dialect alone, so the stub can
share a process with a payload that uses its own dialect.
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["mavlink"]
