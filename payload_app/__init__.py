"""payload_app: tri-modal (RGB, thermal, event) vehicle detection payload for a MAVLink UAV.

The data flow is in :mod:`payload_app.pipeline`; shared domain values in :mod:`payload_app.types`;
configuration in :mod:`payload_app.config`.
"""

__version__ = "0.1.0"
