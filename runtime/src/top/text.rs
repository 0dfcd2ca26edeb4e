//! `pipebot top --once`: the snapshot as plain text (fixed-width, no escape codes), for
//! scripts, logs and bug reports.

use std::fmt::Write;

use super::model::{Level, Snapshot, age_cell, count_cells, rate_cell, row_note};

/// The snapshot as text: header, topic table, panels, alarms.
pub fn render(s: &Snapshot) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "pipebot top: bus {}, rates over {:.1} s of sample stamps",
        s.bus, s.window_s
    );
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "{:<26} {:>8} {:>8} {:>4} {:>4} {:>7} {:>5}",
        "TOPIC", "RATE Hz", "AGE", "PUB", "SUB", "RECV", "LOST"
    );
    for r in &s.topics {
        let (p, sub) = count_cells(r);
        let _ = write!(
            out,
            "{:<26} {:>8} {:>8} {:>4} {:>4} {:>7} {:>5}",
            r.name,
            rate_cell(r),
            age_cell(r),
            p,
            sub,
            r.received,
            r.lost
        );
        if let Some(n) = row_note(r) {
            let _ = write!(out, "  {n}");
        }
        out.push('\n');
    }
    for p in s.panels() {
        let _ = writeln!(out, "\n{}", p.title.to_uppercase());
        for l in &p.lines {
            let mark = if l.level == Level::Alarm { "!" } else { " " };
            if l.label.is_empty() {
                let _ = writeln!(out, "{mark} {}", l.value);
            } else {
                let _ = writeln!(out, "{mark} {:<9} {}", l.label, l.value);
            }
        }
    }
    let alarms = s.alarms();
    let _ = writeln!(out, "\nALARMS");
    if alarms.is_empty() {
        let _ = writeln!(out, "  none");
    }
    for a in alarms {
        let _ = writeln!(out, "! {a}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::top::view::tests::snapshot;

    #[test]
    fn the_text_snapshot_is_a_plain_fixed_width_table() {
        let out = render(&snapshot(true));
        assert!(!out.contains('\u{1b}'), "escape codes in:\n{out}");
        let imu = out.lines().find(|l| l.starts_with("pipebot/imu ")).unwrap();
        assert_eq!(
            imu,
            "pipebot/imu                   200.0     4 ms    1    2     200     0"
        );
        for l in out.lines().filter(|l| l.starts_with("pipebot/")) {
            assert_eq!(l.chars().count(), imu.chars().count(), "{l}");
        }
        assert!(out.contains("! mode      SafeStop"), "{out}");
        assert!(
            out.contains(
                "! ALARM SafeStop: RecoveryFailed (stall: wheel 2 not turning at 1.2 A) [stall]"
            ),
            "{out}"
        );
        let calm = render(&snapshot(false));
        assert!(calm.contains("ALARMS\n  none\n"), "{calm}");
    }
}
