#!/usr/bin/env python3
"""Validates every message of pipebot recordings against its channel's JSON Schema, for
runtime/tests/missions/schema_valid.rs: the `jsonschema` package (a real JSON-Schema validator, draft
2020-12) and the `mcap` package (the reference implementation's reader), not pipebot's code.

Usage: schema_valid.py FILE...  -> one JSON object on stdout:
  {"files": [{"path",
    "channels": {topic: {"schema_name", "schema": the schema, "schema_ok": true | "error text",
      "summary_count": n (the file's Statistics record), "messages": n (read),
      "validated": n, "invalid": n, "errors": ["first few errors"],
      "nulls": {"field.path": n}, "strings": {"field.path": {"value": n}},
      "mutants_rejected": n, "mutants": n, "variants_accepted": n, "variants": n}}}]}
"strings" counts the values of every top-level string field (a mission's states, phases);
"nulls" counts where null occurred (array indices as "[]"). "mutants": altered copies of the
first message of each channel (an unknown key added, a required key removed, an integer set
to null or below its range, a float set to a string, a code to a name it does not have) that
the validator must reject: a validator that accepts everything fails the test. "variants":
copies as serde_json writes other values (each float field null in turn, each code an
unknown number) that it must accept, on every channel, whatever the mission wrote.
Exit 3 if a package is missing (the test then skips, or fails under CI, and says so).
"""
import copy
import json
import sys

try:
    import jsonschema
    from mcap.reader import make_reader
except ImportError as e:  # pragma: no cover
    print(f"python package missing: {e}", file=sys.stderr)
    sys.exit(3)

MAX_ERRORS = 5


def null_paths(value, prefix, out):
    """Counts every null in `value` by its path."""
    if value is None:
        out[prefix] = out.get(prefix, 0) + 1
    elif isinstance(value, dict):
        for k, v in value.items():
            null_paths(v, f"{prefix}.{k}" if prefix else k, out)
    elif isinstance(value, list):
        for v in value:
            null_paths(v, prefix + "[]", out)


def is_code(prop):
    return "anyOf" in prop


def mutants(msg, schema):
    """Altered copies of `msg` that no correct schema of it accepts."""
    out = []
    m = copy.deepcopy(msg)
    m["not_a_field"] = 1
    out.append(m)
    m = copy.deepcopy(msg)
    del m["header"]
    out.append(m)
    m = copy.deepcopy(msg)
    m["header"]["seq"] = None
    out.append(m)
    m = copy.deepcopy(msg)
    m["header"]["stamp_ns"] = -1
    out.append(m)
    for k, v in msg.items():
        if isinstance(v, float) or (isinstance(v, list) and v and isinstance(v[0], float)):
            m = copy.deepcopy(msg)
            m[k] = "1.0"
            out.append(m)
            break
    for k, prop in schema.get("properties", {}).items():
        if is_code(prop) and isinstance(msg.get(k), str):
            m = copy.deepcopy(msg)
            m[k] = "NotAVariant"
            out.append(m)
            break
    return out


def variants(msg, schema):
    """Copies of `msg` as serde_json would write them with other values: a float not finite
    (null), in turn in every float field, and an unknown enumeration code (its number)."""
    out = []
    for k, v in msg.items():
        if isinstance(v, float):
            m = copy.deepcopy(msg)
            m[k] = None
            out.append(m)
        elif isinstance(v, list) and v and isinstance(v[0], float):
            m = copy.deepcopy(msg)
            m[k][0] = None
            out.append(m)
    for k, prop in schema.get("properties", {}).items():
        if is_code(prop) and k in msg:
            known = prop["anyOf"][1]["not"]["enum"]
            m = copy.deepcopy(msg)
            m[k] = next(c for c in range(255, -1, -1) if c not in known)
            out.append(m)
    return out


def check(path):
    channels = {}
    validators = {}
    schemas = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas[ch.schema_id]
            entry = {
                "schema_name": schema.name,
                "schema": None,
                "schema_ok": True,
                "summary_count": counts.get(cid, 0),
                "messages": 0,
                "validated": 0,
                "invalid": 0,
                "errors": [],
                "nulls": {},
                "strings": {},
                "mutants": 0,
                "mutants_rejected": 0,
                "variants": 0,
                "variants_accepted": 0,
            }
            try:
                data = json.loads(schema.data)
                entry["schema"] = data
                schemas[cid] = data
                cls = jsonschema.validators.validator_for(data)
                cls.check_schema(data)
                validators[cid] = cls(data)
            except Exception as e:  # a schema that is not JSON Schema fails the test
                entry["schema_ok"] = f"{type(e).__name__}: {e}"
            channels[ch.topic] = entry
        for schema, ch, message in reader.iter_messages(log_time_order=False):
            entry = channels[ch.topic]
            entry["messages"] += 1
            msg = json.loads(message.data)
            validator = validators.get(ch.id)
            if validator is None:
                continue
            errors = list(validator.iter_errors(msg))
            if errors:
                entry["invalid"] += 1
                for e in errors:
                    if len(entry["errors"]) < MAX_ERRORS:
                        where = "/".join(str(p) for p in e.absolute_path)
                        entry["errors"].append(f"seq {msg.get('header', {}).get('seq')}: "
                                               f"{where}: {e.message}")
            else:
                entry["validated"] += 1
            null_paths(msg, "", entry["nulls"])
            for k, v in msg.items():
                if isinstance(v, str):
                    seen = entry["strings"].setdefault(k, {})
                    seen[v] = seen.get(v, 0) + 1
            if entry["mutants"] == 0:
                for m in mutants(msg, schemas[ch.id]):
                    entry["mutants"] += 1
                    if not validator.is_valid(m):
                        entry["mutants_rejected"] += 1
                for m in variants(msg, schemas[ch.id]):
                    entry["variants"] += 1
                    if validator.is_valid(m):
                        entry["variants_accepted"] += 1
    return {"path": path, "channels": channels}


def main():
    print(json.dumps({"files": [check(p) for p in sys.argv[1:]]}))


if __name__ == "__main__":
    main()
