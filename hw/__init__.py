"""Hardware blocks over CAN that swap in for simulated plants, with safety interlocks."""

from .blocks import CanBlock, LaserController, StageController, Tracker, emergency_stop
from .protocol import DBC_PATH, RIG_DBC, FrameError, load_database, load_dbc_file
from .safety import HardwareFault, Interlock

__all__ = [
           "DBC_PATH",
           "RIG_DBC",
           "CanBlock",
           "FrameError",
           "HardwareFault",
           "Interlock",
           "LaserController",
           "StageController",
           "Tracker",
           "emergency_stop",
           "load_database",
           "load_dbc_file",
]
