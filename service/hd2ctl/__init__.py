"""hd2ctl: online RHONN identification and inverse optimal control of a tracked robot."""

__version__ = "0.1.0"
