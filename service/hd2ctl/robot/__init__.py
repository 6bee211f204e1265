"""The far side of the link: the plant, and the emulator that plays the robot's firmware.

Nothing on the laptop side (identification, control, runtime, api) imports this package;
only the experiments and the embedded-emulator start-up in cli.py put both sides in one process.
"""
