//! `pipebot schema`: message layouts for other languages and the JSON Schemas of
//! the messages as recorded.
//!
//! `--python` writes a Python module of ctypes structures for iceoryx2's Python binding
//! (PyPI package `iceoryx2`, the same 0.10 release as the daemon's), generated from the
//! layout descriptions in `pipebot_msgs::layout` — which are checked against the Rust structs
//! by that crate's tests. iceoryx2 connects a port only when the payload's type name, size and
//! alignment equal the service's, so each structure carries its Rust type's iceoryx2 type name
//! (`type_name()`, which the binding asks for) and the module verifies every size, alignment
//! and field offset when it is imported.
//!
//! `--iceoryx2` writes the `iceoryx2.toml` of the configured bus, with which iceoryx2's own
//! tools (`iox2 service list`) and programs find pipebot's services: put it at
//! `./config/iceoryx2.toml` (in the directory they run in) or
//! `~/.config/iceoryx2/iceoryx2.toml`; `install-service` writes `/etc/iceoryx2/iceoryx2.toml`.
//!
//! `--json` writes the JSON Schema of every topic's messages, the same that each channel of a
//! recording carries (`pipebot_msgs::json_schema`, from the same layouts), for a consumer
//! of `pipebot echo --json` or of a recording that validates before it reads.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use pipebot_msgs::layout::{self, CodeLayout, Kind, Prim, StructLayout};

use pipebot_daemon::exit::Exit;

/// Arguments of `pipebot schema`.
#[derive(Debug, clap::Args)]
pub struct SchemaArgs {
    /// Write a Python module: ctypes structures, enumeration codes, iceoryx2 type names and
    /// topic names (for the `iceoryx2` Python package).
    #[arg(long)]
    pub python: bool,
    /// Write the JSON Schemas (draft 2020-12) of the messages as recorded and as `echo
    /// --json` prints them: one JSON object, topic name -> schema.
    #[arg(long, conflicts_with = "python")]
    pub json: bool,
    /// Write the iceoryx2.toml of the configured bus (root and prefix as `[bus]` says), for
    /// iceoryx2's own tools: `iox2 service list` then lists pipebot's topics.
    #[arg(long, conflicts_with_all = ["python", "json"])]
    pub iceoryx2: bool,
    /// Where to write it (default: standard output).
    #[arg(long, short, value_name = "FILE")]
    pub output: Option<PathBuf>,
}

/// Runs `pipebot schema`.
pub fn main(config: Option<&Path>, args: &SchemaArgs) -> Result<ExitCode, Exit> {
    let text = if args.json {
        json_schemas()
    } else if args.python {
        // The module's default bus is the effective configuration's, so a script on the
        // robot finds the daemon without being told where its bus lives.
        let file = pipebot_config::find_config_file(config);
        let loaded = pipebot_config::Config::load(file.as_deref()).map_err(Exit::usage)?;
        let bus = &loaded.config.bus;
        python_module(&bus.root.to_string_lossy(), &bus.prefix)
    } else if args.iceoryx2 {
        let file = pipebot_config::find_config_file(config);
        let loaded = pipebot_config::Config::load(file.as_deref()).map_err(Exit::usage)?;
        pipebot_daemon::run::bus_options(&loaded.config, "iox2")
            .iceoryx2_toml()
            .map_err(|e| Exit::usage(format_args!("schema --iceoryx2: {e}")))?
    } else {
        return Err(Exit::usage(
            "schema: choose what to write: --python (a Python module), --json (JSON \
             Schemas) or --iceoryx2 (iceoryx2's configuration of the bus)",
        ));
    };
    match &args.output {
        // A closed reader (`| head`) ends it quietly, a failed write is one line and exit 1.
        None => Ok(crate::output::exit_code(
            crate::output::text(&text),
            ExitCode::SUCCESS,
        )),
        Some(path) => {
            std::fs::write(path, text).map_err(|e| {
                Exit::failure(format_args!("schema: cannot write {}: {e}", path.display()))
            })?;
            eprintln!("pipebot: schema: wrote {}", path.display());
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Every topic's JSON Schema, as one pretty-printed JSON object: topic name -> schema.
pub fn json_schemas() -> String {
    let mut all = serde_json::Map::new();
    for t in pipebot_msgs::topics::ALL {
        if let Some(schema) = pipebot_msgs::json_schema_of(t.name) {
            all.insert(t.name.to_owned(), schema);
        }
    }
    let mut text = serde_json::to_string_pretty(&all).unwrap_or_default();
    text.push('\n');
    text
}

/// The ctypes type of a primitive.
fn ctype(p: Prim) -> &'static str {
    match p {
        Prim::U8 => "ctypes.c_uint8",
        Prim::U16 => "ctypes.c_uint16",
        Prim::U32 => "ctypes.c_uint32",
        Prim::U64 => "ctypes.c_uint64",
        Prim::I8 => "ctypes.c_int8",
        Prim::I16 => "ctypes.c_int16",
        Prim::I32 => "ctypes.c_int32",
        Prim::I64 => "ctypes.c_int64",
        Prim::F32 => "ctypes.c_float",
        Prim::F64 => "ctypes.c_double",
    }
}

/// The ctypes expression of a field kind.
fn ctype_of(kind: &Kind) -> String {
    match kind {
        Kind::Prim(p) => ctype(*p).to_owned(),
        Kind::Array(k, n) => format!("({} * {n})", ctype_of(k)),
        Kind::Str(n) => format!("(ctypes.c_char * {n})"),
        Kind::Code(_) => "ctypes.c_uint8".to_owned(),
        Kind::Struct(s) => s.name.to_owned(),
    }
}

/// The enumeration of a field, also inside arrays (`modes: [MotorModeCode; 3]`).
fn code_of(kind: &Kind) -> Option<&CodeLayout> {
    match kind {
        Kind::Code(c) => Some(c),
        Kind::Array(k, _) => code_of(k),
        _ => None,
    }
}

/// `NoEcho` → `NO_ECHO`; Python keywords such as `None` cannot name members.
fn upper_snake(name: &str) -> String {
    let mut out = String::new();
    for (i, c) in name.chars().enumerate() {
        if c.is_uppercase() && i > 0 {
            out.push('_');
        }
        out.extend(c.to_uppercase());
    }
    out
}

/// The Python module `pipebot schema --python` writes; `iceoryx2_config()` defaults to the
/// bus at `bus_root` with prefix `bus_prefix` (`bus.root`, `bus.prefix`).
pub fn python_module(bus_root: &str, bus_prefix: &str) -> String {
    let structs = layout::structs();
    let codes = layout::codes();
    let mut py = String::new();
    let version = env!("CARGO_PKG_VERSION");
    // A JSON string is a valid Python string literal (\uXXXX escapes included).
    let bus_root = serde_json::to_string(bus_root).unwrap_or_default();
    let bus_prefix = serde_json::to_string(bus_prefix).unwrap_or_default();
    let _ = write!(
        py,
        r#""""pipebot bus messages for iceoryx2's Python binding.

Generated by `pipebot schema --python` (pipebot {version}) from the Rust layouts of pipebot-msgs;
do not edit, regenerate it with the daemon it talks to. It holds

* a ctypes structure per message with the Rust `#[repr(C)]` layout (sizes, alignments and
  offsets are verified on import), with `type_name()`: the iceoryx2 type name, which iceoryx2
  compares together with size and alignment before it connects a port;
* the enumeration codes as `enum.IntEnum` (one-byte `...Code` fields hold them);
* `TOPICS`: service name -> payload structure;
* `iceoryx2_config(root, prefix)`: the iceoryx2 configuration of a pipebot bus (`bus.root`,
  `bus.prefix` of pipebot.toml; by default `BUS_ROOT`, `BUS_PREFIX`: the configuration
  `pipebot schema` ran with);
* `to_dict(sample)`: a sample as `pipebot echo --json` prints it.

Example (needs `pip install iceoryx2==0.10.0`)::

    import iceoryx2 as iox2
    import pipebot_msgs as pb

    node = iox2.NodeBuilder.new().config(pb.iceoryx2_config()).create(iox2.ServiceType.Ipc)
    service = node.service_builder(iox2.ServiceName.new(pb.IMU)).publish_subscribe(
        pb.ImuSample).open()
    subscriber = service.subscriber_builder().create()
    sample = subscriber.receive()  # None when nothing new
    if sample is not None:
        print(pb.to_dict(sample.payload().contents))
"""

import ctypes
import enum
import math

PIPEBOT_VERSION = "{version}"
"""The pipebot release this module was generated by."""

ICEORYX2_VERSION = "0.10.0"
"""The iceoryx2 release the daemon is built with; the Python package must be the same."""

BUS_ROOT = {bus_root}
"""`bus.root` of the configuration this module was generated with: iceoryx2's root path."""

BUS_PREFIX = {bus_prefix}
"""`bus.prefix` of that configuration: iceoryx2's prefix of shared-memory segments."""

"#
    );

    for c in &codes {
        let _ = writeln!(
            py,
            "\nclass {}(enum.IntEnum):\n    \"\"\"`{}` codes (stored as `{}`).\"\"\"\n",
            c.name,
            c.name,
            if c.carrier == "u16" {
                "u16".to_owned()
            } else {
                format!("{}: u8", c.carrier)
            }
        );
        for (v, code) in &c.variants {
            let _ = writeln!(py, "    {} = {code}", upper_snake(v));
        }
        py.push('\n');
    }

    for s in &structs {
        python_struct(&mut py, s);
    }

    py.push_str("\nTOPICS = {\n");
    for t in pipebot_msgs::topics::ALL {
        let Some(s) = structs.iter().find(|s| s.type_name == Some(t.type_name)) else {
            continue; // excluded by pipebot-msgs' layout tests
        };
        let _ = writeln!(py, "    {:?}: {},", t.name, s.name);
    }
    py.push_str("}\n\"\"\"Service name of every pipebot topic -> its payload structure.\"\"\"\n\n");
    for t in pipebot_msgs::topics::ALL {
        let konst = upper_snake_topic(t.name);
        let _ = writeln!(py, "{konst} = {:?}", t.name);
    }

    py.push_str(
        r#"

_RUST_NAMES = {
"#,
    );
    for c in &codes {
        let names: Vec<String> = c
            .variants
            .iter()
            .map(|(v, code)| format!("{code}: {v:?}"))
            .collect();
        let _ = writeln!(py, "    {}: {{{}}},", c.name, names.join(", "));
    }
    py.push_str("}\n");

    py.push_str(PY_FOOTER);
    py
}

/// `pipebot/controller/status` → `CONTROLLER_STATUS`.
fn upper_snake_topic(name: &str) -> String {
    name.trim_start_matches("pipebot/")
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_uppercase()
            } else {
                '_'
            }
        })
        .collect()
}

fn python_struct(py: &mut String, s: &StructLayout) {
    let _ = writeln!(
        py,
        "\nclass {}(ctypes.Structure):\n    \"\"\"`{}`: {} bytes, alignment {}{}.\"\"\"\n",
        s.name,
        s.name,
        s.size,
        s.align,
        s.type_name
            .map(|t| format!(", iceoryx2 type name `{t}`"))
            .unwrap_or_default()
    );
    py.push_str("    _fields_ = [\n");
    for f in &s.fields {
        let _ = writeln!(py, "        ({:?}, {}),", f.name, ctype_of(&f.kind));
    }
    py.push_str("    ]\n");
    let codes: Vec<String> = s
        .fields
        .iter()
        .filter_map(|f| code_of(&f.kind).map(|c| format!("{:?}: {}", f.name, c.name)))
        .collect();
    let _ = writeln!(
        py,
        "    _codes_ = {{{}}}\n    \"\"\"Fields holding enumeration codes -> their enumeration.\"\"\"",
        codes.join(", ")
    );
    let offsets: Vec<String> = s
        .fields
        .iter()
        .map(|f| format!("{:?}: {}", f.name, f.offset))
        .collect();
    let _ = writeln!(
        py,
        "    _layout_ = ({}, {}, {{{}}})\n    \"\"\"Rust size, alignment and field offsets, checked on import.\"\"\"",
        s.size,
        s.align,
        offsets.join(", ")
    );
    if let Some(t) = s.type_name {
        let _ = writeln!(
            py,
            "    TYPE_NAME = {t:?}\n\n    @staticmethod\n    def type_name() -> str:\n        \"\"\"The iceoryx2 type name (what the iceoryx2 binding asks for).\"\"\"\n        return {t:?}"
        );
    }
    py.push('\n');
}

/// Helpers and the import-time layout check, the same for every generated module.
const PY_FOOTER: &str = r#"

def _check_layouts():
    for cls in [c for c in globals().values() if isinstance(c, type)
                and issubclass(c, ctypes.Structure) and hasattr(c, "_layout_")]:
        size, align, offsets = cls._layout_
        if ctypes.sizeof(cls) != size or ctypes.alignment(cls) != align:
            raise ImportError(
                f"{cls.__name__}: ctypes lays it out in {ctypes.sizeof(cls)} bytes aligned "
                f"to {ctypes.alignment(cls)}, the Rust type has {size} aligned to {align}")
        for name, offset in offsets.items():
            if getattr(cls, name).offset != offset:
                raise ImportError(
                    f"{cls.__name__}.{name}: offset {getattr(cls, name).offset} in ctypes, "
                    f"{offset} in Rust")


_check_layouts()


def iceoryx2_config(root=None, prefix=None):
    """The iceoryx2 configuration of the pipebot bus with root directory `root` and
    shared-memory prefix `prefix` (`bus.root` and `bus.prefix` of pipebot.toml; `None`:
    `BUS_ROOT`, `BUS_PREFIX`), as the daemon's `BusOptions` build it."""
    import iceoryx2 as iox2

    root = str(BUS_ROOT if root is None else root)
    config = iox2.config.default()
    config.global_cfg.root_path = iox2.Path.new(root if root.endswith("/") else root + "/")
    config.global_cfg.prefix = iox2.FileName.new(BUS_PREFIX if prefix is None else prefix)
    return config


def _plain(value, code=None):
    if isinstance(value, ctypes.Structure):
        return to_dict(value)
    if isinstance(value, bytes):  # a fixed string: bytes up to the first NUL
        return value.decode("utf-8", errors="replace")
    if isinstance(value, ctypes.Array):
        return [_plain(v, code) for v in value]
    if code is not None:
        return _RUST_NAMES[code].get(value, value)
    if isinstance(value, float) and not math.isfinite(value):
        return None  # as serde_json writes NaN
    return value


def to_dict(message):
    """A structure as a dict of plain Python values, like `pipebot echo --json`: codes as
    their Rust variant names (the number for an unknown code), fixed strings as str, NaN as
    None."""
    codes = getattr(type(message), "_codes_", {})
    return {name: _plain(getattr(message, name), codes.get(name))
            for name, _ in message._fields_}
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn module_names_every_message_and_topic() {
        let py = python_module("/tmp/pipebot/bus", "pipebot_");
        for s in layout::structs() {
            assert!(py.contains(&format!("class {}(ctypes.Structure)", s.name)));
            if let Some(t) = s.type_name {
                assert!(py.contains(&format!("return {t:?}")), "{t}");
            }
        }
        for t in pipebot_msgs::topics::ALL {
            assert!(py.contains(&format!("{:?}: ", t.name)), "{}", t.name);
        }
        assert!(py.contains("(\"accel_m_s2\", (ctypes.c_float * 3)),"));
        assert!(py.contains("(\"detail\", (ctypes.c_char * 48)),"));
        assert!(py.contains("    NO_ECHO = 1\n"));
        assert!(py.contains("CONTROLLER_STATUS = \"pipebot/controller/status\""));
        assert!(py.contains("BUS_ROOT = \"/tmp/pipebot/bus\"\n"));
        assert_eq!(upper_snake("RecoveryFailed"), "RECOVERY_FAILED");
    }

    #[test]
    fn json_schemas_name_every_topic_with_its_type() {
        let v: serde_json::Value = serde_json::from_str(&json_schemas()).unwrap();
        assert_eq!(
            v.as_object().unwrap().len(),
            pipebot_msgs::topics::ALL.len()
        );
        for t in pipebot_msgs::topics::ALL {
            assert_eq!(v[t.name]["title"], t.type_name, "{}", t.name);
        }
        assert_eq!(
            v["pipebot/nav"]["properties"]["hold_arc_length_m"]["type"],
            serde_json::json!(["number", "null"])
        );
    }
}
