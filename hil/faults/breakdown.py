"""The campaign's figures that one summary line cannot carry (issue 18): how each upset
was found, which memory was hit, what the damaged media cost.

``python -m hil faults`` prints one line per campaign (trials, detected, recovered, lost
records, hostile packets accepted, crashes); :func:`breakdown_lines` adds, under it:

* ``seu``: per memory class (state, covariance, parameters), the flips between filter
  operations and inside one, and what found them: the operation seal (a flip between
  two operations: caught by construction, reported apart), the entry unit-q check, the
  propagate's motion check, the invariants, the parameter CRC, divergence; then the
  undetected flips, harmless or harmful against the truth. Then the upsets **outside**
  the seal (filter scalars, rate arrays, App scalars, executive), between frames and in
  a frame, with what was detected and recovered.
* ``media``: per damage kind (store / log / checkpoint; bit flip, truncation, CRC-valid
  absurd content) the trials and how many were noticed, the records lost with the
  damage, numbers reused, count mismatches, corrupt restores and the named reasons.
* ``stream``: the NMEA corruptions, including those the XOR checksum cannot see
  (transposition, doubled bytes, two equal flips): wrong fixes and wrong times accepted,
  fixes rejected by the time and motion checks.

The numbers are read from the campaign's result dictionary (``faults.json``); nothing is
computed here. Standard library only.
"""

from __future__ import annotations

__all__ = ["breakdown_lines"]

_SEU_FOUND = (("by_operation_seal", "op-seal"), ("by_entry_unit_q", "unit-q"),
              ("by_motion", "motion"), ("by_invariants", "invariants"), ("by_crc", "crc"),
              ("by_divergence", "divergence"))


def _seu(d: dict) -> list[str]:
    out = []
    for cls, c in d.get("per_class", {}).items():
        found = " ".join(f"{label} {c.get(k, 0)}" for k, label in _SEU_FOUND)
        out.append(f"  {cls:11s} {c['trials']:5d} flips ({c.get('between_operations', 0)} between "
                   f"operations, {c.get('inside_operation', 0)} inside one): {found}; "
                   f"undetected harmless {c.get('undetected_harmless', 0)}, "
                   f"HARMFUL {c.get('undetected_harmful', 0)}")
    o = d.get("outside_seal")
    if o:
        out.append("  outside the state seal:")
        for cls, c in o.get("per_class", {}).items():
            out.append(f"  {cls:15s} {c['trials']:4d} ({c['between_frames']} between frames: "
                       f"{c['detected_between']} detected; {c['in_frame']} in a frame: "
                       f"{c['detected_in_frame']} detected); undetected harmless "
                       f"{c['undetected_harmless']}, HARMFUL {c['undetected_harmful']}; "
                       f"recovered {c['recovered']} (<= {c['recovery_s_max']:.2f} s)")
        if o.get("not_recovered"):
            out.append(f"  not recovered: {o['not_recovered']}")
    return out


def _media(d: dict) -> list[str]:
    kinds = [f"{k} {v['noticed']}/{v['trials']}" for k, v in d.items()
             if isinstance(v, dict) and "trials" in v]
    out = []
    if kinds:
        out.append("  noticed: " + ", ".join(kinds))
    out.append(f"  records lost with their damage {d.get('damaged_records_lost', 0)}, numbers "
               f"reused {d.get('numbers_reused', 0)}, count mismatches "
               f"{d.get('count_mismatches', 0)}, corrupt restores {d.get('corrupt_restores', 0)}")
    if d.get("restores"):
        out.append("  boot refusals: " + ", ".join(f"{k} {v}" for k, v in d["restores"].items()))
    return out


def _stream(d: dict) -> list[str]:
    out = []
    for kind, c in d.get("parser", {}).items():
        out.append(f"  {kind:10s} {c['trials']:5d}: wrong fixes accepted "
                   f"{c['wrong_fixes_accepted']}, wrong time accepted {c['wrong_time_accepted']}, "
                   f"small errors accepted {c['small_errors_accepted']}; rejected by time "
                   f"{c['rejected_time']}, by motion {c['rejected_motion']}")
    return out


_BY_CAMPAIGN = {"seu": _seu, "media": _media, "stream": _stream}


def breakdown_lines(name: str, result: dict) -> list[str]:
    """The detail lines of campaign ``name`` from its result dictionary (the
    ``faults.json`` entry: ``details`` holds the per-class figures); none for a campaign
    whose summary line says all."""
    f = _BY_CAMPAIGN.get(name)
    details = result.get("details") or {}
    return f(details) if f is not None and details else []
