"""Downlink bandwidth: the largest wire size of each packet and the configured set's budget.

:func:`bandwidth_estimate` is what the telemetry service checks before it accepts a
new rate (a rate that would saturate the link is refused) and what ``docs/icd.md``
section 2 tabulates.
"""

from __future__ import annotations

from flight.link import signing
from flight.link.mavlink import halfsat as mav
from flight.link.telemetry_config import MESSAGES

__all__ = ["MAV_OVERHEAD", "packet_bytes", "bandwidth_estimate"]

MAV_OVERHEAD = 10 + 2
"""MAVLink 2 header (STX, len, incompat, compat, seq, sysid, compid, msgid[3]) + CRC."""

def packet_bytes(cls: type, signed: bool = True) -> int:
    """Largest wire size of one packet of message class ``cls`` (bytes).

    MAVLink 2: 10-byte header + payload (at most the full field set; trailing
    zero bytes are truncated on the wire, so this is an upper bound) + 2-byte
    CRC + 13-byte signature when signed.
    """
    return MAV_OVERHEAD + cls.unpacker.size + (signing.SIGNATURE_LEN if signed else 0)


def bandwidth_estimate(cfg: dict) -> dict:
    """Downlink bandwidth of the configured telemetry set (a validated ``telemetry`` dict).

    Everything the spacecraft sends is in one of three budgets: the scheduled live set
    (``rates_hz``), events (STATUSTEXT, rate-limited to ``events_per_s`` packets per
    second by :meth:`flight.link.telemetry.Telemetry.event`) and service traffic (answers, parameter lists,
    backlog replays: a token bucket of ``service_bytes_s``). Returns ``per_message``
    (key -> bytes/s = packet_bytes x rate), ``live_bytes_s`` (their sum plus the events), ``capacity_bytes_s``
    (link_bit_s / bits_per_byte), ``service_bytes_s``, ``live_fraction`` and
    ``fits`` (live set within ``(1 - margin)`` of capacity, and live + service
    within capacity).
    """
    signed = cfg["sign_downlink"]
    per = {k: packet_bytes(MESSAGES[k][0], signed) * r for k, r in cfg["rates_hz"].items()}
    per["statustext"] = packet_bytes(mav.MAVLink_statustext_message, signed) * cfg["events_per_s"]
    live = sum(per.values())
    cap = cfg["link_bit_s"] / cfg["bits_per_byte"]
    fits = live <= (1.0 - cfg["margin"]) * cap and live + cfg["service_bytes_s"] <= cap
    return {"per_message": per, "live_bytes_s": live, "capacity_bytes_s": cap,
            "service_bytes_s": cfg["service_bytes_s"], "live_fraction": live / cap,
            "fits": fits}
