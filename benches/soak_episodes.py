"""Reads the episode files of a soak run (benches/soak.rs) with the official Python `mcap` package,
a reader no one here wrote.

Usage: soak_episodes.py FILE.mcap...

For each file, prints one JSON line: {"file", "ok", "errors", "messages", "by_kind": {kind: n},
"stat_messages", "chunks", "decoded", "read_s"}. A file is ok when:

- the package's indexed reader finds the summary and its statistics (`make_reader().get_summary()`);
- the data section's CRC (the DataEnd record's) matches the bytes from the magic to it;
- every chunk of the summary's chunk indexes is read with the package's `Chunk.read` and
  decompresses to its stated size and CRC (`get_chunk_data_stream(validate_crc=True)`, the package's
  own code), and the chunk count is the statistics';
- the messages inside the chunks, counted per channel, equal the statistics' counts and, chunk by
  chunk, the entries of that chunk's message index records; each is on a channel of the summary;
- every message parsed as JSON is JSON: all messages except /accel and /pga, and every 97th of those.

The records inside a chunk and the message index records are walked with `struct` rather than by
building an object for each message and index entry (the package's `iter_messages` costs about
20 µs a message here, and its stream reader as much for the message indexes: an episode of 5·10^7
messages took longer than the soak); the summary, the statistics and the chunks are decoded by the
package.
"""

import json
import multiprocessing
import os
import struct
import sys
import time
import zlib
from collections import Counter

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import get_chunk_data_stream

_RECORD_HEAD = struct.Struct("<BQ")
# Message: channel_id u16, sequence u32, log_time u64, publish_time u64, then the data.
_MESSAGE_HEAD = struct.Struct("<HIQQ")
# Message index: channel_id u16, byte length of the entries u32 (16 bytes an entry).
_INDEX_HEAD = struct.Struct("<HI")
# Footer: summary_start u64, summary_offset_start u64, summary_crc u32.
_FOOTER = struct.Struct("<QQI")


def data_section_crc_ok(f, size):
    """True if the DataEnd record's CRC (when not 0) matches the bytes before it."""
    f.seek(size - 8 - 29)
    op, length = _RECORD_HEAD.unpack(f.read(9))
    if op != Opcode.FOOTER or length != 20:
        raise ValueError("no footer record before the closing magic")
    summary_start = _FOOTER.unpack(f.read(20))[0]
    data_end = (summary_start if summary_start else size - 8 - 29) - 13
    f.seek(data_end)
    op, length = _RECORD_HEAD.unpack(f.read(9))
    if op != Opcode.DATA_END or length != 4:
        raise ValueError(f"no DataEnd record at offset {data_end}")
    expected = struct.unpack("<I", f.read(4))[0]
    if expected == 0:
        return True
    f.seek(0)
    crc, left = 0, data_end
    while left:
        block = f.read(min(left, 1 << 24))
        if not block:
            raise ValueError("the file ends inside its data section")
        crc = zlib.crc32(block, crc)
        left -= len(block)
    return crc == expected


def index_counts(f, index):
    """Entries per channel in the chunk's message index records."""
    f.seek(index.chunk_start_offset + index.chunk_length)
    data = f.read(index.message_index_length)
    counts = Counter()
    off = 0
    while off < len(data):
        op, rec_len = _RECORD_HEAD.unpack_from(data, off)
        if op == Opcode.MESSAGE_INDEX:
            channel_id, entries_len = _INDEX_HEAD.unpack_from(data, off + 9)
            counts[channel_id] += entries_len // 16
        off += 9 + rec_len
    return counts


def walk_chunk(chunk, channels, state, errors):
    """Messages per channel in the chunk; parses some as JSON."""
    stream, length = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(length)
    counts = Counter()
    if len(data) != length or length != chunk.uncompressed_size:
        errors.append(f"chunk at message time {chunk.message_start_time}: {len(data)} bytes, header says {chunk.uncompressed_size}")
        return counts
    off = 0
    end = len(data)
    unpack_record = _RECORD_HEAD.unpack_from
    unpack_message = _MESSAGE_HEAD.unpack_from
    message_op = Opcode.MESSAGE
    n = state["n"]
    while off < end:
        op, rec_len = unpack_record(data, off)
        body = off + 9
        off = body + rec_len
        if op != message_op:
            continue
        channel_id = unpack_message(data, body)[0]
        counts[channel_id] += 1
        n += 1
        kind = channels.get(channel_id)
        if kind is None:
            errors.append(f"message on channel {channel_id}, which the summary does not list")
            break
        if (kind != "accel" and kind != "pga") or n % 97 == 0:
            json.loads(data[body + 22 : off])
            state["decoded"] += 1
    if off != end:
        errors.append(f"chunk at message time {chunk.message_start_time}: a record runs past its end")
    state["n"] = n
    return counts


def check(path):
    t0 = time.monotonic()
    errors = []
    per_channel = Counter()
    state = {"n": 0, "decoded": 0}
    stat_total = None
    chunks = 0
    by_kind = Counter()
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
            if summary is None or summary.statistics is None:
                raise ValueError("no summary or statistics: the file was not finished")
            stat_total = summary.statistics.message_count
            if not data_section_crc_ok(f, size):
                errors.append("data section CRC mismatch")
            channels = {}
            for cid, ch in summary.channels.items():
                channels[cid] = ch.topic.split("/")[1] if ch.topic.count("/") >= 1 else ch.topic
            for index in summary.chunk_indexes:
                f.seek(index.chunk_start_offset)
                op, _length = _RECORD_HEAD.unpack(f.read(9))
                if op != Opcode.CHUNK:
                    errors.append(f"no chunk record at offset {index.chunk_start_offset}")
                    break
                chunk = Chunk.read(ReadDataStream(f))
                chunks += 1
                counts = walk_chunk(chunk, channels, state, errors)
                if errors:
                    break
                if counts != index_counts(f, index):
                    errors.append(f"chunk at offset {index.chunk_start_offset}: its message index records do not count its messages")
                    break
                per_channel.update(counts)
            stats = dict(summary.statistics.channel_message_counts)
            if stats != dict(per_channel):
                errors.append(f"statistics counts of {len(stats)} channels differ from the messages read")
            if stat_total != state["n"]:
                errors.append(f"statistics message_count {stat_total} != {state['n']} messages read")
            if summary.statistics.chunk_count != chunks:
                errors.append(f"statistics chunk_count {summary.statistics.chunk_count} != {chunks} chunks read")
            for cid, n in per_channel.items():
                by_kind[channels.get(cid, "?")] += n
    except Exception as e:  # anything the reader raises is a failed check
        errors.append(f"{type(e).__name__}: {e}")
    return {
        "file": path,
        "ok": not errors,
        "errors": errors,
        "messages": state["n"],
        "stat_messages": stat_total,
        "chunks": chunks,
        "by_kind": dict(by_kind),
        "decoded": state["decoded"],
        "read_s": round(time.monotonic() - t0, 1),
    }


def main():
    # One process per core, each result printed as it is ready: the files are independent.
    bad = 0
    with multiprocessing.Pool(max(1, min(len(sys.argv) - 1, os.cpu_count() or 1))) as pool:
        for r in pool.imap_unordered(check, sys.argv[1:]):
            bad += not r["ok"]
            print(json.dumps(r), flush=True)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
