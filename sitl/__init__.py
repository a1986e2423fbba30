"""Software-in-the-loop: autopilot stub, UDP hub, synthetic tri-modal world."""
