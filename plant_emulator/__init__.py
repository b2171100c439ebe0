"""The plant emulator: quarter-car physics, actuators, sensors, physical faults and the plant's
CAN node. It imports nothing of the ECU."""
