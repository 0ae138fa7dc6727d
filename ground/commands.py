"""What the ground station sends: its MAVLink identity and the named commands.

* :data:`GCS_SYSID` / :data:`GCS_COMPID`: the system and component id of every packet the
  station signs and sends (255, the usual ground-station id; Mission Planner's component),
  also the source ids the tlog reader and the serial port are opened with.
* :data:`COMMANDS` and :func:`encode_command`: the COMMAND_LONG for each named command of
  the CLI and the viewer (arguments in docs/telemetry_ground.md). Signing happens when the
  message is sent (:meth:`ground.station.Station.send`, the uplink key).
"""

from __future__ import annotations

from flight.link.mavlink import halfsat as mav

__all__ = ["GCS_SYSID", "GCS_COMPID", "COMMANDS", "encode_command"]

GCS_SYSID = 255
GCS_COMPID = mav.MAV_COMP_ID_MISSIONPLANNER


COMMANDS = {
    "reset_filter": mav.MAV_CMD_HALFSAT_RESET_FILTER,
    "save_checkpoint": mav.MAV_CMD_HALFSAT_SAVE_CHECKPOINT,
    "reboot": mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,
    "set_message_interval": mav.MAV_CMD_SET_MESSAGE_INTERVAL,
    "request_backlog": mav.MAV_CMD_HALFSAT_REQUEST_BACKLOG,
}
"""Command names the CLI and viewer accept (arguments in docs/telemetry_ground.md)."""


def encode_command(name: str, args: list[str] | tuple = (), target: int = 1):
    """Build the COMMAND_LONG for ``name`` with CLI-style string ``args``.

    * ``set_message_interval MESSAGE RATE_HZ`` (MESSAGE: name or id; 0 Hz stops it)
    * ``request_backlog FIRST LAST`` (record numbers, inclusive)
    * ``reboot``, ``reset_filter``, ``save_checkpoint``: no arguments
    """
    if name not in COMMANDS:
        raise ValueError(f"unknown command {name!r}; known: {', '.join(COMMANDS)}")
    p = [0.0] * 7
    args = list(args)
    if name == "set_message_interval":
        if len(args) != 2:
            raise ValueError("set_message_interval needs MESSAGE RATE_HZ")
        msg = args[0].upper()
        cls = getattr(mav, f"MAVLink_{msg.lower()}_message", None)
        msgid = cls.id if cls is not None else int(args[0])
        hz = float(args[1])
        p[0], p[1] = float(msgid), (-1.0 if hz == 0 else 1e6 / hz)
    elif name == "request_backlog":
        if len(args) != 2:
            raise ValueError("request_backlog needs FIRST LAST")
        a, b = int(args[0]), int(args[1])
        p[0], p[1], p[2], p[3] = a >> 16, a & 0xFFFF, b >> 16, b & 0xFFFF
    elif name == "reboot":
        p[0] = 1.0
    elif args:
        raise ValueError(f"{name} takes no arguments")
    return mav.MAVLink_command_long_message(target, 0, COMMANDS[name], 0, *p)
