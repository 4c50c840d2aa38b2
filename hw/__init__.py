"""Hardware blocks over CAN that swap in for simulated plants, with safety interlocks."""

from .blocks import CanBlock, LaserController, StageController, Tracker, emergency_stop
from .protocol import RIG_DBC, load_database, load_dbc_file
from .safety import HardwareFault, Interlock

__all__ = ["CanBlock", "LaserController", "StageController", "Tracker", "emergency_stop", "RIG_DBC",
           "load_database", "load_dbc_file", "HardwareFault", "Interlock"]
