//! `--csv`: one row per measurement, for a spreadsheet or a GIS (RFC 4180: a header row,
//! comma-separated, fields with a comma, a quote or a line break quoted, CRLF line ends).

use super::model::{Inspection, flag_words};

/// The header row's column names, in order.
pub const COLUMNS: [&str; 14] = [
    "recording",
    "robot",
    "mission",
    "config",
    "config_name",
    "arc_length_m",
    "sigma_m",
    "quantity",
    "value",
    "unit",
    "flags",
    "settling_s",
    "calibration_age_days",
    "utc_time",
];

/// One field, quoted when it must be.
fn field(s: &str) -> String {
    if s.contains([',', '"', '\r', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

/// The CSV text of every measurement of every recording, recording by recording, each by arc
/// length. A value without a reading is an empty field (its flags say `no reading`); a
/// probe never calibrated has an empty calibration age; the UTC time is empty when the
/// recording has no start time.
pub fn csv(inspections: &[Inspection]) -> String {
    let mut out = COLUMNS.join(",");
    out.push_str("\r\n");
    for ins in inspections {
        for r in &ins.rows {
            let cells = [
                ins.label.clone(),
                ins.summary.robot.clone().unwrap_or_default(),
                r.mission_id.to_string(),
                r.config_index.to_string(),
                r.config_name.clone(),
                format!("{:.3}", r.arc_length_m),
                format!("{:.3}", r.std_m),
                r.quantity_key(),
                if r.has_value() {
                    format!("{}", r.value)
                } else {
                    String::new()
                },
                r.unit().to_owned(),
                flag_words(r.flags).join("; "),
                format!("{:.1}", r.settling_s),
                if r.calibration_age_days == super::model::NEVER_CALIBRATED_DAYS {
                    String::new()
                } else {
                    r.calibration_age_days.to_string()
                },
                r.utc.clone().unwrap_or_default(),
            ];
            let line: Vec<String> = cells.iter().map(|c| field(c)).collect();
            out.push_str(&line.join(","));
            out.push_str("\r\n");
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_are_quoted_only_when_they_must_be() {
        assert_eq!(field("ec"), "ec");
        assert_eq!(field("a,b"), "\"a,b\"");
        assert_eq!(field("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(field("two\nlines"), "\"two\nlines\"");
    }
}
