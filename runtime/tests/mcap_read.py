#!/usr/bin/env python3
"""Independent reader of pipebot recordings for runtime/tests/record.rs: the `mcap` package
(the reference implementation's Python library), not pipebot's Rust code.

Usage: mcap_read.py FILE...  -> one JSON object on stdout:
  {"files": [{"path", "schemas": {id: {name, encoding, data}}, "channels": {id: {topic,
    schema_id, message_encoding}}, "messages": [[topic, sequence, log_time, payload]],
    "metadata": {name: {...}}, "truncated": null | "error text",
    "indexed_count": n | null}]}
Messages are in file order, read linearly record by record (what is left of a file cut short
reads up to its last complete record); for a complete file the indexed reader (summary,
chunk indexes: what Foxglove uses) is run too and its message count given.
Exit 3 if the mcap package is missing (the test then skips and says so).
"""
import json
import sys

try:
    from mcap.reader import make_reader
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
except ImportError as e:  # pragma: no cover
    print(f"python mcap package missing: {e}", file=sys.stderr)
    sys.exit(3)


def read(path):
    out = {
        "path": path,
        "schemas": {},
        "channels": {},
        "messages": [],
        "metadata": {},
        "truncated": None,
        "indexed_count": None,
    }
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    out["schemas"][rec.id] = {
                        "name": rec.name,
                        "encoding": rec.encoding,
                        "data": json.loads(rec.data) if rec.data else None,
                    }
                elif isinstance(rec, Channel):
                    out["channels"][rec.id] = {
                        "topic": rec.topic,
                        "schema_id": rec.schema_id,
                        "message_encoding": rec.message_encoding,
                    }
                elif isinstance(rec, Message):
                    topic = out["channels"][rec.channel_id]["topic"]
                    out["messages"].append(
                        [topic, rec.sequence, rec.log_time, json.loads(rec.data)]
                    )
                elif isinstance(rec, Metadata):
                    out["metadata"][rec.name] = dict(rec.metadata)
        except Exception as e:  # a file cut short ends in a partial record
            out["truncated"] = f"{type(e).__name__}: {e}"
    if out["truncated"] is None:
        with open(path, "rb") as f:
            r = make_reader(f)
            out["indexed_count"] = sum(1 for _ in r.iter_messages(log_time_order=False))
    return out


def main():
    print(json.dumps({"files": [read(p) for p in sys.argv[1:]]}))


if __name__ == "__main__":
    main()
