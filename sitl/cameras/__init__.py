"""Simulated network cameras: the SITL world served over RFP/1 (frames) and EVT 3.0 (events)."""
