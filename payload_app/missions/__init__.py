"""Missions as a pilot plans them: mission items, QGroundControl ``.plan`` files, the upload client.

* :mod:`~payload_app.missions.items` -- :class:`MissionItem` (a MISSION_ITEM_INT as a value) and the
  MAV_CMD / MAV_FRAME / MAV_MISSION_RESULT numbers the mission protocol uses.
* :mod:`~payload_app.missions.plan_file` -- read and write QGroundControl plan files (JSON).
* :mod:`~payload_app.missions.upload` -- upload a mission to an autopilot and start it, and follow
  its progress (MISSION_CURRENT, MISSION_ITEM_REACHED).
"""
