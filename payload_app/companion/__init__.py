"""Companion-computer health for ground stations: ONBOARD_COMPUTER_STATUS and STATUSTEXT warnings."""
