"""tsdob: task-space disturbance-observer control of a redundant 7-DOF arm."""

__version__ = "0.1.0"
