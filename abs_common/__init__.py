"""Shared bus layer of the ECU and the plant emulator: transport, DBC codec, E2E, errors.

Nothing here knows the physics: the ECU package imports this, never the plant.
"""
