"""Recordings (MCAP): what the robot link and the camera delivered, written down and played back."""
