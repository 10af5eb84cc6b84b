"""Adapters for the robot's sensor link: the wire format, the serial reader, the simulator."""
