"""The regenerative ABS ECU (device under test). Talks only CAN; never imports the plant."""
