"""The rig's CAN protocol: a DBC database (``hw/data/rig.dbc``, shipped as package data), loading
and frame validation.

The bench has three devices behind a CAN bridge: the laser controller (diode power, repetition
rate, shutter), the XY stage controller and the image tracker. All frames are 11-bit (standard) ids
with DLC 8 (ESTOP: 1); a lower id has the higher priority and the emergency stop has the highest:

| id    | message        | direction | signals |
|-------|----------------|-----------|---------|
| 0x001 | ESTOP          | any → all | `stop` |
| 0x100 | LASER_CMD      | host → laser | `power_mW` (0–2000, 0.1 mW), `rate_Hz`, `shutter`, `hold_ms`, `seq` |
| 0x101 | LASER_STATUS   | laser → host | `power_mW`, `interlock`, `emitting`, `fault`, `seq` |
| 0x200 | STAGE_CMD      | host → stage | `vx_um_s`, `vy_um_s` (±3276.7, 0.1 µm/s), `period_us`, `hold_ms`, `seq` |
| 0x201 | STAGE_STATUS   | stage → host | `x_um`, `y_um` (±83886 µm, 0.01 µm), `fault`, `seq` |
| 0x300 | TRACKER_POSE   | tracker → host | `x_px`, `y_px` (0.01 px), `heading_mrad` (0.5 mrad), `frame` |
| 0x301 | TRACKER_LATCH  | tracker → host | `qx_um`, `qy_um` (stage at the frame), `seq`, `in_view`, `frame_lo` |
| 0x3F0 | SIM_POSE       | host → simulated rig | robot pose on the arena (simulated plants only) |
| 0x3F1 | SIM_TIME       | host → simulated rig | lock-step clock of the simulated tracker, `t_ns`, `seq` |

Every energising command carries a wall-clock hold (``hold_ms``): the device turns the laser off
(and stops the stage) by itself when no valid command arrives within it, and latches fault 4.
Every command carries a sequence number that its status echoes; the host accepts exactly the
status with its last sequence number (a duplicated, late or reordered status is a protocol fault).
``docs/hardware.md`` is the firmware author's description; the DBC opens in ``cantools`` and
``python -m can.viewer``.

``dbc=`` of the hardware blocks takes the rig's default, a path to a ``.dbc`` file, DBC text, or a
``cantools`` database with the same message and signal names (other ids for other firmware).
"""

from __future__ import annotations

import os
from functools import lru_cache
from importlib import resources

#: path of the rig's DBC file (package data)
DBC_PATH = str(resources.files("hw") / "data" / "rig.dbc")
#: the rig's DBC text
RIG_DBC = resources.files("hw").joinpath("data/rig.dbc").read_text()

#: fault codes of LASER_STATUS.fault / STAGE_STATUS.fault
FAULTS = {0: "ok", 1: "power above limit", 2: "interlock open", 3: "emergency stop", 4: "hold expired",
          5: "invalid command", 6: "travel limit"}
OK, POWER_LIMIT, INTERLOCK_OPEN, ESTOP, HOLD_EXPIRED, INVALID, TRAVEL_LIMIT = range(7)

REQUIRED = {
    "ESTOP": ("stop",),
    "LASER_CMD": ("power_mW", "rate_Hz", "shutter", "hold_ms", "seq"),
    "LASER_STATUS": ("power_mW", "interlock", "emitting", "fault", "seq"),
    "STAGE_CMD": ("vx_um_s", "vy_um_s", "period_us", "hold_ms", "seq"),
    "STAGE_STATUS": ("x_um", "y_um", "fault", "seq"),
    "TRACKER_POSE": ("x_px", "y_px", "heading_mrad", "frame"),
    "TRACKER_LATCH": ("qx_um", "qy_um", "seq", "in_view", "frame_lo"),
    "SIM_POSE": ("x_um", "y_um", "heading_mrad"),
    "SIM_TIME": ("t_ns", "seq"),
}


class FrameError(ValueError):
    """A received frame that is not a valid frame of the protocol (the reason is the message)."""


@lru_cache(maxsize=16)
def _load_text(dbc_text: str):
    import cantools
    return cantools.database.load_string(dbc_text, database_format="dbc")


def load_database(dbc=None):
    """The cantools database for ``dbc``: None (the rig's), a cantools ``Database``, a path to a DBC
    file, or DBC text. Raises ``ValueError`` naming the missing message or signal when the
    database lacks one the blocks use."""
    import cantools
    if dbc is None:
        db = _load_text(RIG_DBC)
    elif isinstance(dbc, cantools.database.can.Database):
        db = dbc
    elif isinstance(dbc, os.PathLike) or (isinstance(dbc, str) and "\n" not in dbc and "BO_" not in dbc):
        if not os.path.exists(dbc):
            raise FileNotFoundError(f"DBC file {str(dbc)!r} does not exist (dbc= takes a path, DBC text "
                                    f"or a cantools Database)")
        db = _load_file(os.path.abspath(os.fspath(dbc)), os.path.getmtime(dbc))
    elif isinstance(dbc, str):
        db = _load_text(dbc)
    else:
        raise TypeError(f"dbc must be a path, DBC text or a cantools Database, got {type(dbc).__name__}")
    check_database(db)
    return db


@lru_cache(maxsize=16)
def _load_file(path: str, mtime: float):
    import cantools
    return cantools.database.load_file(path)


def load_dbc_file(path):
    """A cantools database from a DBC file on disk (for firmware with its own ids)."""
    return load_database(os.fspath(path))


def check_database(db) -> None:
    names = {m.name: m for m in db.messages}
    for msg, sigs in REQUIRED.items():
        if msg not in names:
            raise ValueError(f"DBC lacks message {msg!r} (the hardware blocks need {sorted(REQUIRED)})")
        have = {s.name for s in names[msg].signals}
        missing = [s for s in sigs if s not in have]
        if missing:
            raise ValueError(f"DBC message {msg!r} lacks signal(s) {missing}")


def validate(db, msg) -> tuple[str, dict]:
    """``(message name, decoded signals)`` of a received python-can message, or :class:`FrameError`
    when it is an error frame, a remote frame, of the wrong id type (11 vs 29 bit), of the wrong
    length, or has a signal outside its DBC range."""
    if msg.is_error_frame:
        raise FrameError(f"CAN error frame (id 0x{msg.arbitration_id:X}, data {bytes(msg.data).hex()})")
    try:
        m = db.get_message_by_frame_id(msg.arbitration_id)
    except KeyError:
        raise FrameError(f"unknown id 0x{msg.arbitration_id:X}") from None
    if bool(msg.is_extended_id) != bool(m.is_extended_frame):
        kind = "29-bit" if msg.is_extended_id else "11-bit"
        raise FrameError(f"{kind} frame with id 0x{msg.arbitration_id:X}: {m.name} is "
                         f"{'29' if m.is_extended_frame else '11'}-bit")
    if msg.is_remote_frame:
        raise FrameError(f"remote frame for {m.name}")
    if msg.dlc != m.length or len(msg.data) != m.length:
        raise FrameError(f"{m.name} with DLC {msg.dlc} (expected {m.length})")
    sig = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
    for s in m.signals:
        v = sig[s.name]
        eps = 1e-9 * max(1.0, abs(s.scale))
        if (s.minimum is not None and v < s.minimum - eps) or (s.maximum is not None and v > s.maximum + eps):
            raise FrameError(f"{m.name}.{s.name} = {v:g} {s.unit or ''} outside its range "
                             f"[{s.minimum:g}, {s.maximum:g}]".replace("  ", " "))
    return m.name, sig


def encode(db, name: str, **signals):
    """A python-can message for ``name`` (strict: a value outside the DBC range raises
    ``cantools`` ``EncodeError``)."""
    import can
    m = db.get_message_by_name(name)
    return can.Message(arbitration_id=m.frame_id, data=m.encode(signals, strict=True),
                       is_extended_id=m.is_extended_frame)
