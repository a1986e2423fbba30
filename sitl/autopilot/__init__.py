"""Autopilot stub: a scripted pymavlink vehicle for SITL."""
