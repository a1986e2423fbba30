"""Mission control: the MAVLink camera protocol, commands, parameters and the detection switch.

Entry point: :class:`payload_app.control.server.ControlServer` (an async context manager on the
link). It drives the stages through the Protocols in :mod:`payload_app.control.protocols`.

Modules: ``server`` (routing, addressing, signing, ACKs), ``camera_protocol`` (one camera
component), ``capture_state`` (the shared trigger state), ``detection_command`` and
``detection_state`` (MAV_CMD_USER_1, warm-up, OFF/WARMING/ACTIVE/DEGRADED), ``parameters`` and
``param_protocol`` (persisted REAL32 parameters), ``statustext`` (rate-limited outbox),
``commands`` (request/reply types, parameter checks).
"""
