#!/usr/bin/env python3
"""A plain Foxglove-protocol WebSocket client for runtime/tests/missions/foxglove.rs: the
`websockets` package for the socket, the `jsonschema` package (draft 2020-12) for the
messages, nothing of pipebot's.

Usage: foxglove_client.py URL [--max-seconds S] [--never-read]

Connects with the subprotocol foxglove.sdk.v1 (the wire format of foxglove.websocket.v1
under the name the server accepts), reads `serverInfo` and every `advertise`, subscribes to
every channel advertised and prints one line `subscribed N` on stdout once it has (the
server advertises all its channels in one message on connecting). Then:

* by default, collects the binary `messageData` frames (opcode 1, subscription id u32 LE, log
  time u64 LE, payload) until the server closes the connection (the daemon stops) or S
  seconds pass, and prints one JSON object:
  {"server_info": {...}, "closed_by_server": bool,
   "channels": {topic: {"id", "encoding", "schema_name", "schema_encoding",
     "schema_ok": true | "error text", "schema": the schema, "messages": n, "invalid": n, "errors": [first few],
     "wrong_time": n (log time != the payload's header.stamp_ns), "backwards": n (a log time
     before the one before on the channel), "first_ns", "last_ns"}}};
* with --never-read, stops reading (a client that has gone to sleep: its socket's receive
  buffer is kept small, so the server's queue for it fills) until it is killed.

Exit 3 if a package is missing (the test then skips, or fails under CI, and says so).
"""
import json
import socket
import struct
import sys
import time

try:
    import jsonschema
    from websockets.sync.client import connect
except ImportError as e:  # pragma: no cover
    print(f"python package missing: {e}", file=sys.stderr)
    sys.exit(3)

SUBPROTOCOL = "foxglove.sdk.v1"
MAX_ERRORS = 5


def read(ws, max_seconds, never_read):
    """Reads until the server closes or max_seconds pass: (serverInfo, channels, closed)."""
    if ws.subprotocol != SUBPROTOCOL:
        sys.exit(f"server chose subprotocol {ws.subprotocol!r}")

    server_info = None
    channels = {}  # channel id -> its record
    subs = {}  # subscription id -> channel id
    validators = {}
    last = {}
    deadline = time.monotonic() + max_seconds
    announced = False
    closed_by_server = False
    while time.monotonic() < deadline:
        try:
            frame = ws.recv(timeout=1.0)
        except TimeoutError:
            continue
        except Exception:  # the connection closed
            closed_by_server = True
            break
        if isinstance(frame, str):
            msg = json.loads(frame)
            op = msg.get("op")
            if op == "serverInfo":
                server_info = msg
            elif op == "advertise":
                new = []
                for c in msg["channels"]:
                    sub_id = len(subs) + 1
                    subs[sub_id] = c["id"]
                    rec = {
                        "id": c["id"], "topic": c["topic"], "encoding": c["encoding"],
                        "schema_name": c.get("schemaName"),
                        "schema_encoding": c.get("schemaEncoding"),
                        "messages": 0, "invalid": 0, "errors": [], "wrong_time": 0,
                        "backwards": 0, "first_ns": None, "last_ns": None,
                    }
                    try:
                        schema = json.loads(c["schema"])
                        jsonschema.Draft202012Validator.check_schema(schema)
                        validators[c["id"]] = jsonschema.Draft202012Validator(schema)
                        rec["schema_ok"] = True
                        rec["schema"] = schema
                    except Exception as e:  # not JSON, or not a JSON Schema
                        rec["schema_ok"] = str(e)[:300]
                    channels[c["id"]] = rec
                    new.append({"id": sub_id, "channelId": c["id"]})
                ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                if not announced:
                    # The server advertises every channel it has in one message on
                    # connecting (its channels exist before it listens).
                    print(f"subscribed {len(subs)}", flush=True)
                    announced = True
                    if never_read:
                        # Asleep: nothing is read from now on.
                        while True:
                            time.sleep(3600)
            continue
        if len(frame) < 13 or frame[0] != 1:
            continue
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        chan = subs.get(sub_id)
        if chan is None:
            continue
        rec = channels[chan]
        rec["messages"] += 1
        try:
            payload = json.loads(frame[13:])
        except ValueError as e:
            payload = None
            rec["invalid"] += 1
            if len(rec["errors"]) < MAX_ERRORS:
                rec["errors"].append(f"not JSON: {e}")
        if payload is not None and chan in validators:
            errors = list(validators[chan].iter_errors(payload))
            if errors:
                rec["invalid"] += 1
                if len(rec["errors"]) < MAX_ERRORS:
                    rec["errors"].append(errors[0].message[:300])
        stamp = source = None
        if isinstance(payload, dict) and isinstance(payload.get("header"), dict):
            stamp = payload["header"].get("stamp_ns")
            source = payload["header"].get("source")
        if stamp != log_time:
            rec["wrong_time"] += 1
        # Per publisher: a topic with several (the heartbeat: one per component) interleaves
        # their streams as they are polled.
        key = (chan, source)
        if key in last and log_time < last[key]:
            rec["backwards"] += 1
        last[key] = log_time
        if rec["first_ns"] is None:
            rec["first_ns"] = log_time
        rec["last_ns"] = log_time
    return server_info, channels, closed_by_server


def main():
    args = sys.argv[1:]
    url = args[0]
    max_seconds = 600.0
    if "--max-seconds" in args:
        max_seconds = float(args[args.index("--max-seconds") + 1])
    never_read = "--never-read" in args

    sock = None
    if never_read:
        host, port = url.removeprefix("ws://").rsplit(":", 1)
        sock = socket.create_connection((host.strip("[]"), int(port)))
        # A small receive buffer: the server's socket fills after a few kB, then its queue.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    with connect(url, subprotocols=[SUBPROTOCOL], sock=sock, max_size=None,
                 open_timeout=60, close_timeout=5) as ws:
        server_info, channels, closed_by_server = read(ws, max_seconds, never_read)
    print(json.dumps({
        "server_info": server_info,
        "closed_by_server": closed_by_server,
        "channels": {c["topic"]: c for c in channels.values()},
    }))


if __name__ == "__main__":
    main()
