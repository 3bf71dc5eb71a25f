"""Transports behind one neutral port interface: CAN and MAVLink."""
