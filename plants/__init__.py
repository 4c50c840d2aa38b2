"""Physics blocks of the microrobots and the rig (one import line per module; extend by adding lines)."""

from .laser import LaserSource, gaussian_rect_power, CW, PULSED, BURST
from .thermal import OptoThermalLumped, OptoThermalFirstOrder
from .cta import CTA
from . import presets
from .camera import Camera
from .stage import Stage
from .servo import VisualServo
from .eta import ETA
from .serpenbot import SerpenBotDynamics, LegSpeeds, DifferentialDrive
from .solarpede import SolarPede
from .chevbot import ChevBot1D, ChevBot2D
from . import contact
