"""Synthetic tri-modal world: roads, vehicles, clutter, and the RGB/thermal/event renderer."""
