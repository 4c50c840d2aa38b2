"""The rig's CAN protocol, as a DBC database (cantools), and helpers to encode/decode it.

The bench has three devices behind a CAN bridge: the laser controller (diode power, repetition
rate, shutter), the XY stage controller and the image tracker. Messages (11-bit ids, lower id =
higher priority; the emergency stop has the highest):

| id    | message        | direction | signals |
|-------|----------------|-----------|---------|
| 0x001 | ESTOP          | host → all | `stop` |
| 0x100 | LASER_CMD      | host → laser | `power_mW` (0–2000), `rate_Hz` (0–60000), `shutter`, `seq` |
| 0x101 | LASER_STATUS   | laser → host | `power_mW`, `interlock` (1 = tripped), `fault`, `seq` |
| 0x200 | STAGE_CMD      | host → stage | `vx_um_s`, `vy_um_s` (±3276.7, 0.1 µm/s), `period_us`, `seq` |
| 0x201 | STAGE_STATUS   | stage → host | `x_um`, `y_um` (±83886 µm, 0.01 µm), `seq` |
| 0x300 | TRACKER_POSE   | tracker → host | `x_px`, `y_px` (0.01 px), `heading_mrad`, `frame` |

Every command carries a sequence counter that its status reply echoes, so the host can run in
lock-step with a device (hardware-in-the-loop at simulation speed: ``STAGE_CMD.period_us`` says how
long the command holds) or against the wall clock (``realtime=True`` in the blocks).
Use your own DBC with the same message and signal names to match other firmware.
"""

from __future__ import annotations

from functools import lru_cache

RIG_DBC = """VERSION ""

NS_ :

BS_:

BU_: HOST LASER STAGE TRACKER

BO_ 1 ESTOP: 1 HOST
 SG_ stop : 0|1@1+ (1,0) [0|1] "" LASER,STAGE

BO_ 256 LASER_CMD: 8 HOST
 SG_ power_mW : 0|16@1+ (0.1,0) [0|2000] "mW" LASER
 SG_ rate_Hz : 16|16@1+ (1,0) [0|60000] "Hz" LASER
 SG_ shutter : 32|1@1+ (1,0) [0|1] "" LASER
 SG_ seq : 40|16@1+ (1,0) [0|65535] "" LASER

BO_ 257 LASER_STATUS: 8 LASER
 SG_ power_mW : 0|16@1+ (0.1,0) [0|2000] "mW" HOST
 SG_ interlock : 16|1@1+ (1,0) [0|1] "" HOST
 SG_ fault : 24|8@1+ (1,0) [0|255] "" HOST
 SG_ seq : 40|16@1+ (1,0) [0|65535] "" HOST

BO_ 512 STAGE_CMD: 8 HOST
 SG_ vx_um_s : 0|16@1- (0.1,0) [-3276.8|3276.7] "um/s" STAGE
 SG_ vy_um_s : 16|16@1- (0.1,0) [-3276.8|3276.7] "um/s" STAGE
 SG_ period_us : 32|16@1+ (1,0) [0|65535] "us" STAGE
 SG_ seq : 48|16@1+ (1,0) [0|65535] "" STAGE

BO_ 513 STAGE_STATUS: 8 STAGE
 SG_ x_um : 0|24@1- (0.01,0) [-83886.08|83886.07] "um" HOST
 SG_ y_um : 24|24@1- (0.01,0) [-83886.08|83886.07] "um" HOST
 SG_ seq : 48|16@1+ (1,0) [0|65535] "" HOST

BO_ 768 TRACKER_POSE: 8 TRACKER
 SG_ x_px : 0|20@1- (0.01,0) [-5242.88|5242.87] "px" HOST
 SG_ y_px : 20|20@1- (0.01,0) [-5242.88|5242.87] "px" HOST
 SG_ heading_mrad : 40|14@1- (1,0) [-8192|8191] "mrad" HOST
 SG_ frame : 54|10@1+ (1,0) [0|1023] "" HOST
"""

#: fault codes in LASER_STATUS.fault
FAULTS = {0: "ok", 1: "power above limit", 2: "interlock open", 3: "emergency stop", 4: "watchdog"}


@lru_cache(maxsize=8)
def load_database(dbc_text: str = RIG_DBC):
    """The cantools database for a DBC text (default: the rig's)."""
    import cantools
    return cantools.database.load_string(dbc_text, database_format="dbc")


def load_dbc_file(path):
    """A cantools database from a DBC file on disk (for firmware with its own ids)."""
    import cantools
    return cantools.database.load_file(str(path))
