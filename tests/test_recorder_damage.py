"""Sensor-log reader after damage (issue 18): one flipped bit used to lose, in median, half
of the log (the reader stopped at the first bad record). The reference is the injection:
which record's bytes were hit; every other record must come back intact and in order."""

import struct

import pytest

from flight.app.recorder import Kind, SensorLog, read_log

_REC = 16  # <BBHqI> record header
_CRC = 4


class _Clock:
    def __init__(self):
        self.t = 0

    def __call__(self):
        return self.t


def _log(path, n=60):
    clock = _Clock()
    log = SensorLog(path, {"info": {"test": True}}, clock)
    written, offsets = [], []
    for i in range(n):
        clock.t = 1_000_000 * i
        kind = (Kind.I2C_READ, Kind.SERIAL_RX, Kind.ANALOG, Kind.MARK)[i % 4]
        payload = bytes([(7 * i + j) & 0xFF for j in range(3 + (i * 13) % 40)])
        if kind == Kind.ANALOG:
            payload = struct.pack("<2d", i * 0.5, -i)
        log.append(kind, i % 3, i, payload, t_ns=1_000_000 * i)
        written.append((int(kind), i % 3, i, 1_000_000 * i, payload))
    log.close()
    data = path.read_bytes()
    whole = read_log(path)
    assert [(r.kind, r.status, r.channel, r.t_ns, r.payload) for r in whole.records] == written
    pos = whole.valid_bytes
    for r in reversed(whole.records):  # record offsets, from the end
        pos -= _REC + len(r.payload) + _CRC
        offsets.append(pos)
    offsets.reverse()
    return data, written, offsets


def _as_tuples(got):
    return [(r.kind, r.status, r.channel, r.t_ns, r.payload) for r in got.records]


def test_a_flipped_bit_anywhere_in_a_record_loses_that_record_only(tmp_path):
    """Every bit of the header of records at the start, middle and end, and bits of the
    payload and CRC: exactly the hit record is missing; damage inside is listed, a
    damaged last record is reported as a cut end."""
    p = tmp_path / "s.hsl"
    data, written, offs = _log(p)
    q = tmp_path / "d.hsl"
    for k in (0, 1, 29, 58, 59):
        start = offs[k]
        size = _REC + len(written[k][4]) + _CRC
        bits = list(range(_REC * 8)) + [(size - 1) * 8 + 7, (size - 3) * 8, (_REC + 1) * 8 + 2]
        for bit in bits:
            d = bytearray(data)
            d[start + bit // 8] ^= 1 << (bit % 8)
            q.write_bytes(bytes(d))
            got = read_log(q)
            assert _as_tuples(got) == written[:k] + written[k + 1:], (k, bit)
            if k < len(written) - 1:
                assert len(got.damaged) == 1 and got.damaged[0][0] == start and not got.truncated
            else:
                assert got.truncated and not got.damaged


@pytest.mark.parametrize("cut_every", [1])
def test_truncation_at_every_offset_keeps_every_record_before_the_cut(tmp_path, cut_every):
    p = tmp_path / "s.hsl"
    data, written, offs = _log(p, n=20)
    ends = [o + _REC + len(w[4]) + _CRC for o, w in zip(offs, written, strict=True)]
    q = tmp_path / "c.hsl"
    for cut in range(offs[0], len(data) + 1, cut_every):
        q.write_bytes(data[:cut])
        got = read_log(q)
        n = sum(1 for e in ends if e <= cut)
        assert _as_tuples(got) == written[:n], cut
        assert got.truncated == (cut not in ends and cut != offs[0])
        assert not got.damaged


def test_a_corrupt_metadata_length_keeps_the_records(tmp_path):
    """The metadata length field flipped high: the metadata is lost, the records are not."""
    p = tmp_path / "s.hsl"
    data, written, _ = _log(p)
    d = bytearray(data)
    d[8 + 2 + 3] ^= 0x40  # high byte of the <I> metadata length
    p.write_bytes(bytes(d))
    got = read_log(p)
    assert got.meta is None and "length" in got.meta_error
    assert _as_tuples(got) == written


def test_a_damaged_burst_costs_only_the_records_it_touches(tmp_path):
    p = tmp_path / "s.hsl"
    data, written, offs = _log(p)
    d = bytearray(data)
    a, b = offs[10] + 5, offs[14] + 3  # from inside record 10 to inside record 14
    d[a:b] = bytes(b - a)
    p.write_bytes(bytes(d))
    got = read_log(p)
    assert _as_tuples(got) == written[:10] + written[15:]


def test_a_flipped_bit_in_the_fixed_header_loses_no_record(tmp_path):
    """The magic and the version field are outside every CRC: bit 4 of the version (it
    read 17) made the fault campaign's log unreadable, every record lost to one bit
    (issue 18). Every bit of the magic, the version and the metadata length, one at a
    time: every record comes back in order, and the damage is named."""
    p = tmp_path / "s.hsl"
    data, written, _ = _log(p)
    q = tmp_path / "d.hsl"
    for bit in range((8 + 2 + 4) * 8):
        d = bytearray(data)
        d[bit // 8] ^= 1 << (bit % 8)
        q.write_bytes(bytes(d))
        got = read_log(q)
        assert _as_tuples(got) == written, bit
        assert got.meta_error, bit  # the damage is named, never silent
        if bit < 80:  # magic or version: the metadata itself is intact and still read
            assert "header damaged" in got.meta_error, bit
            assert got.meta is not None and got.meta.get("info") == {"test": True}, bit
        else:  # the metadata length: the metadata is lost, not the records
            assert got.meta is None, bit


def test_another_format_or_file_behind_a_near_magic_is_still_refused(tmp_path):
    """The recovery needs an intact record of this format: a newer version's file whose
    records do not parse as this version's, and a file of other bytes that starts one
    bit from the magic, are refused with the reason, as before."""
    p = tmp_path / "s.hsl"
    data, _, offs = _log(p, n=10)
    d = bytearray(data)
    d[8] = 2  # version 2 ...
    for k in range(offs[0], len(d)):  # ... whose records are not ours
        d[k] ^= 0x5A
    q = tmp_path / "v2.hsl"
    q.write_bytes(bytes(d))
    with pytest.raises(ValueError, match="version 2"):
        read_log(q)
    other = bytearray(b"HSATLOG\x01" + bytes(range(256)) * 4)
    q.write_bytes(bytes(other))
    with pytest.raises(ValueError, match="not a halfsat sensor log"):
        read_log(q)
