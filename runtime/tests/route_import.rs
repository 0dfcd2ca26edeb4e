//! `pipebot route import-epanet` end to end: EPANET's Net3 to a route map that
//! `pipebot check-config` accepts and `pipebot plan` plans finitely, and the refusals (exit 2,
//! one line naming the pipe, the node or the file and line).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn pipebot(args: &[&str], config: Option<&Path>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    c.args(args)
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG");
    if let Some(f) = config {
        c.arg("--config").arg(f);
    }
    c.output().unwrap()
}

fn net(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../schemas/route/tests/data/epanet")
        .join(name)
        .to_str()
        .unwrap()
        .to_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn an_imported_route_passes_check_config_and_plans_finitely() {
    let dir = tempfile::tempdir().unwrap();
    let route = dir.path().join("net3.toml");
    let out = pipebot(
        &[
            "route",
            "import-epanet",
            &net("Net3.inp"),
            "--from",
            "163",
            "--to",
            "166",
            "-o",
            route.to_str().unwrap(),
        ],
        None,
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("2 links, 195.07 m of pipe, 1 configurations"),
        "{}",
        stderr(&out)
    );
    let config = dir.path().join("pipebot.toml");
    std::fs::write(&config, "[route]\nmap = \"net3.toml\"\n").unwrap();
    let out = pipebot(&["check-config", config.to_str().unwrap()], None);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("1 configurations, 195.07 m"), "{text}");
    let out = pipebot(&["plan", "--json", route.to_str().unwrap()], None);
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let plan: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(plan["segments"].as_array().map(Vec::len), Some(3));
    // `plan` exits 2 on any non-finite figure (tests/bad_route.rs): exit 0 is a finite plan.
    // To standard output without -o: the same text.
    let out = pipebot(
        &[
            "route",
            "import-epanet",
            &net("Net3.inp"),
            "--from",
            "163",
            "--to",
            "166",
        ],
        None,
    );
    assert_eq!(out.status.code(), Some(0));
    assert_eq!(out.stdout, std::fs::read(&route).unwrap());
    // With the flows of EPANET's own hydraulic run: 3.484 GPM along both 14-in pipes.
    let out = pipebot(
        &[
            "route",
            "import-epanet",
            &net("Net3.inp"),
            "--from",
            "163",
            "--to",
            "166",
            "--flows",
            &net("Net3-flows-t0.csv"),
        ],
        None,
    );
    assert_eq!(out.status.code(), Some(0), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.matches("flow_m_s = 0.0022\n").count(), 2, "{text}");
}

#[test]
fn refusals_are_one_line_and_exit_2() {
    let cases: [(&[&str], &str); 4] = [
        (
            &["--from", "31", "--to", "32"],
            "pipe 31 is too small for the robot",
        ),
        (&["--from", "9", "--to", "10"], "pump 9"),
        (
            &["--from", "10", "--to", "nowhere"],
            "--to node \"nowhere\" is not in the network",
        ),
        (&["--from", "10", "--to", "10"], "the same node"),
    ];
    for (args, needle) in cases {
        let mut all = vec!["route", "import-epanet"];
        let n1 = net("Net1.inp");
        all.push(&n1);
        all.extend_from_slice(args);
        let out = pipebot(&all, None);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(out.stdout.is_empty());
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    // A malformed line: file and line.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.inp");
    // Pipe 11, the only 14-in pipe, on line 29.
    let text = std::fs::read_to_string(net("Net1.inp"))
        .unwrap()
        .replace("5280        \t14 ", "abc         \t14 ");
    std::fs::write(&bad, text).unwrap();
    let out = pipebot(
        &[
            "route",
            "import-epanet",
            bad.to_str().unwrap(),
            "--from",
            "10",
            "--to",
            "13",
        ],
        None,
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("bad.inp:29: [PIPES]: length \"abc\""), "{err}");
}
