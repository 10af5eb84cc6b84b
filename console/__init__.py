"""Operator console for remotely changing the attachment of a hydraulic demolition robot."""

__version__ = "0.1.0"
