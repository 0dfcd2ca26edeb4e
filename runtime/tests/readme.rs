//! The README's commands stay true: every verb of `pipebot --help` has a row in its command
//! table and every row names a verb that exists, every option a row shows is one the verb (or
//! one of its subcommands) takes, and every `pipebot …` / `cargo run --release -- …` line of
//! its shell blocks parses (`--help` of the verb it names).
//!
//! The daemon's own row (`pipebotd`) is checked by the daemon crate's tests, which can run
//! that binary.

use std::collections::BTreeSet;
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_pipebot");
const README: &str = include_str!("../../README.md");

fn help(args: &[&str]) -> String {
    let out = Command::new(BIN)
        .env("PIPEBOT_CONFIG", "")
        .args(args)
        .arg("--help")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "pipebot {} --help: {:?}\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// The names listed under `Commands:` in a help text (without `help`).
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_owned)
        .collect()
}

/// A verb's help and its subcommands' helps, recursively: every option it takes.
fn all_help(path: &[&str]) -> String {
    let mut text = help(path);
    for sub in subcommands(&text.clone()) {
        let mut p = path.to_vec();
        p.push(&sub);
        text.push_str(&all_help(&p));
    }
    text
}

/// `--long` options in a piece of text.
fn long_options(text: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let b = text.as_bytes();
    let mut i = 0;
    while i + 2 < b.len() {
        if b[i] == b'-' && b[i + 1] == b'-' && (i == 0 || !b[i - 1].is_ascii_alphanumeric()) {
            let start = i + 2;
            let mut j = start;
            while j < b.len() && (b[j].is_ascii_lowercase() || b[j] == b'-') {
                j += 1;
            }
            if j > start {
                out.insert(text[start..j].trim_end_matches('-').to_owned());
            }
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// The command table's rows for `pipebot`: (verb, the first cell).
fn table_rows() -> Vec<(String, String)> {
    README
        .lines()
        .skip_while(|l| !l.starts_with("## Commands"))
        .take_while(|l| !l.starts_with("Exit codes"))
        .filter_map(|l| {
            let cell = l.strip_prefix("| `pipebot ")?;
            let first = cell.split(" | ").next().unwrap_or(cell);
            let verb = first
                .split(|c: char| c.is_whitespace() || c == '`')
                .next()?
                .to_owned();
            Some((verb, first.to_owned()))
        })
        .collect()
}

#[test]
fn every_verb_has_a_row_and_every_row_a_verb() {
    let verbs: BTreeSet<String> = subcommands(&help(&[])).into_iter().collect();
    let rows: BTreeSet<String> = table_rows().into_iter().map(|(v, _)| v).collect();
    assert!(verbs.len() >= 15, "{verbs:?}");
    let undocumented: Vec<_> = verbs.difference(&rows).collect();
    let unknown: Vec<_> = rows.difference(&verbs).collect();
    assert!(
        undocumented.is_empty(),
        "verbs without a README row: {undocumented:?}"
    );
    assert!(unknown.is_empty(), "README rows of no verb: {unknown:?}");
}

#[test]
fn every_option_a_row_shows_is_one_the_verb_takes() {
    let rows = table_rows();
    assert!(rows.len() >= 15);
    let mut wrong = Vec::new();
    for (verb, cell) in &rows {
        let takes = long_options(&all_help(&[verb]));
        for opt in long_options(cell) {
            if !takes.contains(&opt) {
                wrong.push(format!("pipebot {verb}: --{opt}"));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "README options the command does not take: {wrong:?}"
    );
}

#[test]
fn the_shell_lines_name_verbs_and_options_that_exist() {
    let mut in_block = false;
    let mut checked = 0;
    let mut wrong = Vec::new();
    for line in README.lines() {
        if line.starts_with("```") {
            in_block = !in_block && line.trim() == "```sh";
            continue;
        }
        if !in_block {
            continue;
        }
        let line = line.split(" #").next().unwrap_or(line).trim();
        for part in line.split("&&") {
            let words: Vec<&str> = part.split_whitespace().collect();
            let rest = match words.as_slice() {
                ["cargo", "run", "--release", "--", rest @ ..] => rest,
                ["sudo", "pipebot", rest @ ..] | ["pipebot", rest @ ..] => rest,
                ["sudo", "-u", "pipebot", "pipebot", rest @ ..] => rest,
                _ => continue,
            };
            let Some(verb) = rest.first() else { continue };
            let verbs = subcommands(&help(&[]));
            if !verbs.iter().any(|v| v == verb) {
                wrong.push(format!("{part}: no verb {verb}"));
                continue;
            }
            let takes = long_options(&all_help(&[verb]));
            for opt in long_options(&rest[1..].join(" ")) {
                if !takes.contains(&opt) {
                    wrong.push(format!("{part}: --{opt}"));
                }
            }
            checked += 1;
        }
    }
    assert!(checked >= 5, "only {checked} shell lines checked");
    assert!(wrong.is_empty(), "README shell lines: {wrong:?}");
}

#[test]
fn the_check_reads_options_and_verbs_as_intended() {
    assert_eq!(
        long_options("`pipebot run [--only C1,C2] [--sim [--seed N]]` -o F --x-y"),
        ["only", "seed", "sim", "x-y"]
            .iter()
            .map(|s| (*s).to_owned())
            .collect()
    );
    assert!(long_options("a--b and 2--3").is_empty());
    let rows = table_rows();
    assert!(
        rows.iter()
            .any(|(v, c)| v == "route" && c.contains("import-epanet"))
    );
    assert!(!rows.iter().any(|(v, _)| v.starts_with("pipebotd")));
}
