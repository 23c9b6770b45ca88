"""An ``mcap doctor --strict-message-order`` style check of an MCAP file, parsed byte by byte
(not with the writer's library): magic, record framing, chunk CRCs and time ranges, the data
section and summary CRCs, every channel's schema and every message's channel defined before
use, messages in log-time order across the file, statistics and chunk indexes that match."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = range(1, 9)
STATISTICS, METADATA, DATA_END = 0x0B, 0x0C, 0x0F


class _Reader:
    def __init__(self, data: bytes, pos: int = 0):
        self.data, self.pos = data, pos

    def take(self, fmt: str):
        v = struct.unpack_from("<" + fmt, self.data, self.pos)
        self.pos += struct.calcsize("<" + fmt)
        return v[0] if len(v) == 1 else v

    def string(self) -> str:
        n = self.take("I")
        self.pos += n
        return self.data[self.pos - n:self.pos].decode()

    def raw(self, n: int) -> bytes:
        self.pos += n
        return self.data[self.pos - n:self.pos]

    def string_map(self) -> dict:
        end = self.take("I") + self.pos
        out = {}
        while self.pos < end:
            k = self.string()
            out[k] = self.string()
        return out


def records(data: bytes, start: int, end: int):
    """(offset, opcode, content) of each record in ``data[start:end]``."""
    pos = start
    while pos < end:
        assert pos + 9 <= end, f"record header cut at {pos}"
        op, n = struct.unpack_from("<BQ", data, pos)
        assert pos + 9 + n <= end, f"record {op:#x} at {pos} runs past its section"
        yield pos, op, data[pos + 9:pos + 9 + n]
        pos += 9 + n


def doctor(path: str | Path) -> dict:
    """Check the file; AssertionError naming the first fault. Returns what it found."""
    data = Path(path).read_bytes()
    assert data[:8] == MAGIC and data[-8:] == MAGIC, "magic"
    footer_at = len(data) - 8 - (9 + 20)
    op, n = struct.unpack_from("<BQ", data, footer_at)
    assert (op, n) == (FOOTER, 20), "footer"
    summary_start, summary_offset_start, summary_crc = struct.unpack_from(
        "<QQI", data, footer_at + 9)
    data_end = summary_start or footer_at
    schemas, channels, counts, chunks = {}, {}, {}, {}
    found = {"messages": 0, "chunks": 0, "last_log_ns": 0, "sequences": set()}
    first = True

    def on_message(content: bytes, where: str) -> int:
        cid, seq, log_ns, _pub = struct.unpack_from("<HIQQ", content)
        assert cid in channels, f"{where}: message on channel {cid}, not defined before"
        assert log_ns >= found["last_log_ns"], (
            f"{where}: log time {log_ns} before the previous message's {found['last_log_ns']} "
            f"(--strict-message-order)")
        found["last_log_ns"] = log_ns
        found["messages"] += 1
        found["sequences"].add(seq)
        counts[cid] = counts.get(cid, 0) + 1
        return log_ns

    def on_definition(op: int, content: bytes, where: str) -> None:
        r = _Reader(content)
        if op == SCHEMA:
            sid, name, enc = r.take("H"), r.string(), r.string()
            body = r.raw(r.take("I"))
            assert sid != 0 and schemas.get(sid, (name, enc, body)) == (name, enc, body), where
            schemas[sid] = (name, enc, body)
        else:
            cid, sid, topic, enc, meta = r.take("H"), r.take("H"), r.string(), r.string(), \
                r.string_map()
            assert sid == 0 or sid in schemas, f"{where}: channel {topic} -> schema {sid} unknown"
            assert channels.get(cid, (sid, topic, enc, meta)) == (sid, topic, enc, meta), where
            channels[cid] = (sid, topic, enc, meta)

    for at, op, content in records(data, 8, data_end):
        where = f"record {op:#x} at {at}"
        if first:
            assert op == HEADER, "first record is not a Header"
            found["profile"] = _Reader(content).string()
            first = False
        elif op in (SCHEMA, CHANNEL):
            on_definition(op, content, where)
        elif op == MESSAGE:
            on_message(content, where)
        elif op == CHUNK:
            r = _Reader(content)
            t0, t1, size, crc = r.take("QQQI")
            compression = r.string()
            assert compression == "", f"{where}: compression {compression!r} (not checked here)"
            body = r.raw(r.take("Q"))
            assert len(body) == size, f"{where}: uncompressed size"
            assert crc == 0 or crc == zlib.crc32(body), f"{where}: chunk CRC"
            times = []
            for sub_at, sub_op, sub in records(body, 0, len(body)):
                sub_where = f"{where}, inner record {sub_op:#x} at {sub_at}"
                if sub_op == MESSAGE:
                    times.append(on_message(sub, sub_where))
                else:
                    assert sub_op in (SCHEMA, CHANNEL), sub_where
                    on_definition(sub_op, sub, sub_where)
            if times:
                assert (t0, t1) == (min(times), max(times)), f"{where}: chunk time range"
            chunks[at] = (9 + len(content), t0, t1)
            found["chunks"] += 1
        elif op == DATA_END:
            data_crc = struct.unpack_from("<I", content)[0]
            assert data_crc == 0 or data_crc == zlib.crc32(data[:at]), "data section CRC"
        else:
            assert op in (MESSAGE_INDEX, METADATA, 0x09), f"{where}: unexpected in data"
    if summary_start:
        assert summary_crc == 0 or summary_crc == zlib.crc32(
            data[summary_start:footer_at + 9 + 16]), "summary CRC"
        stats = None
        for at, op, content in records(data, summary_start, summary_offset_start or footer_at):
            where = f"summary record {op:#x} at {at}"
            if op in (SCHEMA, CHANNEL):
                on_definition(op, content, where)  # must equal the data section's
            elif op == CHUNK_INDEX:
                t0, t1, offset, length = struct.unpack_from("<QQQQ", content)
                assert chunks.get(offset) == (length, t0, t1), f"{where}: no such chunk"
            elif op == STATISTICS:
                stats = _Reader(content)
        if stats is not None:
            n_msg, n_schema, n_channel = stats.take("Q"), stats.take("H"), stats.take("I")
            stats.take("IIIQQ")
            per_channel = {}
            end = stats.take("I") + stats.pos
            while stats.pos < end:
                cid = stats.take("H")
                per_channel[cid] = stats.take("Q")
            assert n_msg == found["messages"], "statistics: message count"
            assert (n_schema, n_channel) == (len(schemas), len(channels)), "statistics"
            assert per_channel == counts, "statistics: per-channel counts"
    found.update(schemas=schemas, channels=channels, counts=counts)
    return found
