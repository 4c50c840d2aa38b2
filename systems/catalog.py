"""Registration of the built-in systems with their run defaults (used by ``microcosim run``)."""

from cosim.registry import SystemSpec, register_system

from .chevbot import chevbot_1d, chevbot_2d

register_system(SystemSpec(
    "chevbot_1d", chevbot_1d,
    "ChevBot 1D stick-slip, Fig. 4-5 setting (5 kHz, 1.74e7 W/m^2, eq. 4-19, Table III)",
    duration=0.02, step=1e-6, interval=2e-6,
    record=["laser.irradiance", "actuator.F", "body.x", "body.v", "body.x1_dot", "body.x2_dot",
            "body.stuck", "body.normal", "body.liftoff"],
    plots=[("ChevBot 1D stick-slip (cf. Fig. 4-5)",
            ["laser.irradiance", "actuator.F", "body.x", "body.x2_dot", "body.stuck", "body.normal"])]))
