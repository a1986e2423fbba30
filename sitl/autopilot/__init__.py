"""Autopilot stub: a scripted pymavlink vehicle for SITL.

* :mod:`~sitl.autopilot.trajectory` -- ``Trajectory(scenario, seed).state_at(t_s) -> TrueState``,
  the TRUE flight (shared ground truth; stable API). Built from
  :mod:`~sitl.autopilot.mission_plan` (legs, lawnmower, timeline) and
  :mod:`~sitl.autopilot.attitude` (attitude laws, wobble).
* :mod:`~sitl.autopilot.stub` -- ``AutopilotStub``: flies it in real time over MAVLink, with
  :mod:`~sitl.autopilot.boot_clock`, :mod:`~sitl.autopilot.streams`,
  :mod:`~sitl.autopilot.inbound` (TIMESYNC, commands, parameters), :mod:`~sitl.autopilot.params`,
  :mod:`~sitl.autopilot.messages` (encoders, measurement noise), :mod:`~sitl.autopilot.delay_line`
  (latency, jitter, loss), :mod:`~sitl.autopilot.transport` (UDP URLs) and
  :mod:`~sitl.autopilot.truth_log`.
* Missions: :mod:`~sitl.autopilot.mission_protocol` (upload/download state machine),
  :mod:`~sitl.autopilot.mission_runner` (arming, modes, start, progress, payload commands),
  :mod:`~sitl.autopilot.plan_flight` (mission items -> the same timeline the scripted survey uses)
  and :mod:`~sitl.autopilot.flight_path` (``stub.trajectory``: the flown trajectory, replaced when a
  mission starts).
"""
