"""Reads a railquake episode file with the official Python `mcap` package (a reader no one here
wrote) and checks it against what the Rust test sent.

Usage: check_episode.py EXPECTED.json

EXPECTED.json: {"file", "counts": {topic: n}, "start_log_time_ns", "end_log_time_ns",
"metadata": {record: {key: value}}, "schema_encoding", "message_encoding", "truncated"}.
Prints "OK ..." and exits 0, or prints the differences and exits 1.
"""

import json
import sys
from collections import Counter

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap.records import Message, Metadata, Channel, Schema


def check_finished(path, exp, errors):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            errors.append("no summary or statistics: the file was not finished")
            return None
        stats = summary.statistics
        topics = {c.id: c.topic for c in summary.channels.values()}
        for c in summary.channels.values():
            if c.message_encoding != exp["message_encoding"]:
                errors.append(f"{c.topic}: message encoding {c.message_encoding!r}")
            schema = summary.schemas.get(c.schema_id)
            if schema is None or schema.encoding != exp["schema_encoding"]:
                errors.append(f"{c.topic}: schema {schema!r}")
            else:
                json.loads(schema.data)  # the schema itself is JSON
        stat_counts = {topics[cid]: n for cid, n in stats.channel_message_counts.items()}
        if stat_counts != exp["counts"]:
            errors.append(f"statistics counts {stat_counts} != sent {exp['counts']}")
        if stats.message_start_time != exp["start_log_time_ns"]:
            errors.append(f"statistics start {stats.message_start_time} != {exp['start_log_time_ns']}")
        if stats.message_end_time != exp["end_log_time_ns"]:
            errors.append(f"statistics end {stats.message_end_time} != {exp['end_log_time_ns']}")
        counts = Counter()
        first, last = None, None
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            counts[channel.topic] += 1
            data = json.loads(message.data)  # every message is JSON
            if channel.topic.startswith("/accel/"):
                if message.publish_time != data["t_ns"]:
                    errors.append(f"{channel.topic}: publish time {message.publish_time} != t_ns {data['t_ns']}")
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
        if dict(counts) != exp["counts"]:
            errors.append(f"message counts {dict(counts)} != sent {exp['counts']}")
        if (first, last) != (exp["start_log_time_ns"], exp["end_log_time_ns"]):
            errors.append(f"time range {first}..{last} != {exp['start_log_time_ns']}..{exp['end_log_time_ns']}")
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        return meta, sum(counts.values())


def check_truncated(path, exp, errors):
    """A .part file: stream records until the truncation, like a crash-recovery tool would."""
    counts = Counter()
    channels = {}
    meta = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    counts[channels[record.channel_id]] += 1
                    json.loads(record.data)
                elif isinstance(record, Metadata):
                    meta[record.name] = dict(record.metadata)
        except Exception as e:  # the truncation
            print(f"stream ended: {type(e).__name__}: {e}")
    for topic, n in exp.get("min_counts", {}).items():
        if counts[topic] < n:
            errors.append(f"{topic}: {counts[topic]} < {n} messages before the truncation")
    return meta, sum(counts.values())


def main():
    exp = json.load(open(sys.argv[1]))
    errors = []
    if exp["truncated"]:
        result = check_truncated(exp["file"], exp, errors)
    else:
        result = check_finished(exp["file"], exp, errors)
    if result is not None:
        meta, n = result
        for record, keys in exp["metadata"].items():
            for k, v in keys.items():
                got = meta.get(record, {}).get(k)
                if got != v:
                    errors.append(f"metadata {record}.{k} = {got!r:.80} != {v!r:.80}")
    if errors:
        print("\n".join(errors))
        sys.exit(1)
    print(f"OK {exp['file']}: {n} messages")


if __name__ == "__main__":
    main()
