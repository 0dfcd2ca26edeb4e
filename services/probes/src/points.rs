//! The EZO circuits' calibration points and the standards they take (docs/probes.md,
//! "Commands and replies, per circuit"): what `pipebot probe calibrate` accepts on its command
//! line and what the probe service accepts on the bus, checked by the same code.

use pipebot_msgs::{CalPoint, Quantity};

/// The five EZO circuits, in the order the node reads them (the RTD first, for the others'
/// temperature compensation).
pub const PROBES: [Quantity; 5] = [
    Quantity::Temperature,
    Quantity::Ph,
    Quantity::Orp,
    Quantity::Conductivity,
    Quantity::DissolvedOxygen,
];

/// The EZO circuit named `key` (`ph`, `orp`, `ec`, `do`, `rtd`); `None` for anything else,
/// the pressure transducer included (it has no calibration command).
pub fn probe(key: &str) -> Option<Quantity> {
    Quantity::from_key(key).filter(|q| PROBES.contains(q))
}

/// The probe keys, comma-separated, for messages.
pub fn probe_keys() -> String {
    let keys: Vec<&str> = PROBES.iter().map(|q| q.key()).collect();
    keys.join(", ")
}

/// The word the command line and the calibration record use for `point`.
pub const fn point_key(point: CalPoint) -> &'static str {
    match point {
        CalPoint::Mid => "mid",
        CalPoint::Low => "low",
        CalPoint::High => "high",
        CalPoint::Dry => "dry",
        CalPoint::Single => "single",
        CalPoint::Atmospheric => "atmospheric",
        CalPoint::Zero => "zero",
    }
}

/// The point named `word` (see [`point_key`]).
pub fn point_from_key(word: &str) -> Option<CalPoint> {
    CalPoint::ALL
        .iter()
        .copied()
        .find(|p| point_key(*p) == word)
}

/// The calibration points circuit `probe` has, in the order a calibration applies them.
pub fn points_of(probe: Quantity) -> &'static [CalPoint] {
    match probe {
        Quantity::Ph => &[CalPoint::Mid, CalPoint::Low, CalPoint::High],
        Quantity::Conductivity => &[
            CalPoint::Dry,
            CalPoint::Single,
            CalPoint::Low,
            CalPoint::High,
        ],
        Quantity::DissolvedOxygen => &[CalPoint::Atmospheric, CalPoint::Zero],
        Quantity::Orp | Quantity::Temperature => &[CalPoint::Single],
        Quantity::Pressure => &[],
    }
}

/// `probe`'s points as a list for messages (`mid, low, high`).
pub fn point_list(probe: Quantity) -> String {
    let words: Vec<&str> = points_of(probe).iter().map(|p| point_key(*p)).collect();
    words.join(", ")
}

/// Whether a calibration at `point` takes the standard's value (dry, in air and the zero
/// solution take none).
pub const fn takes_value(point: CalPoint) -> bool {
    !matches!(
        point,
        CalPoint::Dry | CalPoint::Atmospheric | CalPoint::Zero
    )
}

/// What one calibration point of one circuit means, for `pipebot probe --help` and the docs.
pub fn point_meaning(probe: Quantity, point: CalPoint) -> &'static str {
    match (probe, point) {
        (Quantity::Ph, CalPoint::Mid) => "the mid buffer (pH 7.00); first: clears low and high",
        (Quantity::Ph, CalPoint::Low) => "the low buffer (pH 4.00), after mid",
        (Quantity::Ph, CalPoint::High) => "the high buffer (pH 10.00), after mid and low",
        (Quantity::Conductivity, CalPoint::Dry) => "probe dry, in air; always first",
        (Quantity::Conductivity, CalPoint::Single) => "one-point, in a standard (µS/cm)",
        (Quantity::Conductivity, CalPoint::Low) => "two-point: the lower standard (µS/cm)",
        (Quantity::Conductivity, CalPoint::High) => "two-point: the upper standard (µS/cm)",
        (Quantity::DissolvedOxygen, CalPoint::Atmospheric) => "probe in air (100 % saturation)",
        (Quantity::DissolvedOxygen, CalPoint::Zero) => "in the zero-oxygen solution",
        (Quantity::Orp, CalPoint::Single) => "in a standard solution (mV, 225 usual)",
        (Quantity::Temperature, CalPoint::Single) => "at a known temperature (°C)",
        _ => "not a point of this circuit",
    }
}

/// The standards circuit `probe` accepts: (lowest, highest, whether the lowest is allowed,
/// how it is said).
fn value_range(probe: Quantity) -> (f64, f64, bool, &'static str) {
    match probe {
        Quantity::Ph => (0.0, 14.0, true, "a pH standard is 0 to 14 pH"),
        Quantity::Conductivity => (
            0.0,
            f64::MAX,
            false,
            "a conductivity standard is above 0 µS/cm (the circuit cannot calibrate to 0: that \
             is the dry point)",
        ),
        Quantity::Orp => (
            -1019.9,
            1019.9,
            true,
            "an ORP standard is -1019.9 to 1019.9 mV",
        ),
        Quantity::Temperature => (
            -126.0,
            1254.0,
            true,
            "a temperature standard is -126 to 1254 °C",
        ),
        Quantity::DissolvedOxygen | Quantity::Pressure => (0.0, 0.0, true, "no value"),
    }
}

/// Checks that circuit `probe` has `point`; the error names both and the points it has.
pub fn check_point(probe: Quantity, point: CalPoint) -> Result<(), String> {
    if points_of(probe).contains(&point) {
        return Ok(());
    }
    if points_of(probe).is_empty() {
        return Err(format!("{} has no calibration", probe.key()));
    }
    Err(format!(
        "{} has no calibration point {}; its points: {}",
        probe.key(),
        point_key(point),
        point_list(probe)
    ))
}

/// Checks the standard's `value` for a calibration of `probe` at `point` (which
/// [`check_point`] accepted): finite and in the circuit's range, or 0 for the points that take
/// none.
pub fn check_value(probe: Quantity, point: CalPoint, value: f64) -> Result<(), String> {
    if !takes_value(point) {
        return if value == 0.0 {
            Ok(())
        } else {
            Err(format!(
                "{} {} takes no value (got {value})",
                probe.key(),
                point_key(point)
            ))
        };
    }
    let (lo, hi, lo_included, said) = value_range(probe);
    let above_lo = if lo_included { value >= lo } else { value > lo };
    if value.is_finite() && above_lo && value <= hi {
        Ok(())
    } else {
        Err(format!("{value} is out of range: {said}"))
    }
}

/// A calibration step as an operator writes it: `ph mid 7`, `ec dry`, `orp 225`.
pub fn describe(probe: Quantity, point: CalPoint, value: f64) -> String {
    match point {
        CalPoint::Single => format!("{} {value}", probe.key()),
        p if takes_value(p) => format!("{} {} {value}", probe.key(), point_key(p)),
        p => format!("{} {}", probe.key(), point_key(p)),
    }
}

/// Parses `pipebot probe calibrate PROBE POINT [VALUE]`'s words into the circuit, the point and
/// the standard's value. `POINT` may be the value itself for a one-point circuit (`orp 225`,
/// `rtd 100.0`, `ec 12880`). The error is one line naming the argument at fault.
pub fn parse_calibration(
    probe_word: &str,
    point_word: &str,
    value_word: Option<&str>,
) -> Result<(Quantity, CalPoint, f64), String> {
    let probe = probe(probe_word).ok_or_else(|| {
        format!(
            "PROBE {probe_word:?}: not a probe; expected one of {}",
            probe_keys()
        )
    })?;
    let (point, value_word, value_arg) = match point_from_key(point_word) {
        Some(p) => (p, value_word, "VALUE"),
        None if number(point_word).is_some() => {
            if !points_of(probe).contains(&CalPoint::Single) {
                return Err(format!(
                    "POINT {point_word:?}: {} needs a point before the value: {}",
                    probe.key(),
                    point_list(probe)
                ));
            }
            if let Some(extra) = value_word {
                return Err(format!(
                    "VALUE {extra:?}: {} {point_word} is a one-point calibration and takes \
                     one value",
                    probe.key()
                ));
            }
            (CalPoint::Single, Some(point_word), "POINT")
        }
        None => {
            return Err(format!(
                "POINT {point_word:?}: not a calibration point of {}; its points: {}",
                probe.key(),
                point_list(probe)
            ));
        }
    };
    check_point(probe, point).map_err(|e| format!("POINT {point_word:?}: {e}"))?;
    let value = match (takes_value(point), value_word) {
        (false, None) => 0.0,
        (false, Some(v)) => {
            return Err(format!(
                "VALUE {v:?}: {} {} takes no value",
                probe.key(),
                point_key(point)
            ));
        }
        (true, None) => {
            return Err(format!(
                "VALUE: {} {} needs the standard's value ({})",
                probe.key(),
                point_key(point),
                point_meaning(probe, point)
            ));
        }
        (true, Some(v)) => number(v).ok_or_else(|| format!("{value_arg} {v:?}: not a number"))?,
    };
    check_value(probe, point, value).map_err(|e| format!("{value_arg} {e}"))?;
    Ok((probe, point, value))
}

/// A plain decimal number (`7`, `7.00`, `-50`, `1e3` is refused: a standard is written out).
fn number(word: &str) -> Option<f64> {
    let digits = word.strip_prefix('-').unwrap_or(word);
    let ok = !digits.is_empty()
        && digits.chars().all(|c| c.is_ascii_digit() || c == '.')
        && digits.matches('.').count() <= 1
        && digits.chars().any(|c| c.is_ascii_digit());
    ok.then(|| word.parse().ok()).flatten()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_circuit_has_its_datasheet_points_and_nothing_else() {
        assert!(check_point(Quantity::Ph, CalPoint::Mid).is_ok());
        assert!(check_point(Quantity::Conductivity, CalPoint::Dry).is_ok());
        assert!(check_point(Quantity::DissolvedOxygen, CalPoint::Zero).is_ok());
        assert_eq!(
            check_point(Quantity::Ph, CalPoint::Dry).unwrap_err(),
            "ph has no calibration point dry; its points: mid, low, high"
        );
        assert_eq!(
            check_point(Quantity::DissolvedOxygen, CalPoint::Mid).unwrap_err(),
            "do has no calibration point mid; its points: atmospheric, zero"
        );
        assert!(check_point(Quantity::Orp, CalPoint::Low).is_err());
        assert!(check_point(Quantity::Pressure, CalPoint::Single).is_err());
        for p in CalPoint::ALL {
            assert_eq!(point_from_key(point_key(*p)), Some(*p));
        }
        assert_eq!(probe("pressure"), None);
        assert_eq!(probe("ec"), Some(Quantity::Conductivity));
    }

    #[test]
    fn values_are_checked_against_each_circuits_range() {
        assert!(check_value(Quantity::Ph, CalPoint::Mid, 7.0).is_ok());
        assert!(check_value(Quantity::Ph, CalPoint::Low, 0.0).is_ok());
        assert!(check_value(Quantity::Ph, CalPoint::High, 14.0).is_ok());
        assert!(check_value(Quantity::Ph, CalPoint::High, 14.01).is_err());
        assert!(check_value(Quantity::Ph, CalPoint::Mid, f64::NAN).is_err());
        assert!(check_value(Quantity::Conductivity, CalPoint::Single, 0.0).is_err());
        assert!(check_value(Quantity::Conductivity, CalPoint::High, 80_000.0).is_ok());
        assert!(check_value(Quantity::Conductivity, CalPoint::Dry, 0.0).is_ok());
        assert!(check_value(Quantity::Conductivity, CalPoint::Dry, 5.0).is_err());
        assert!(check_value(Quantity::Orp, CalPoint::Single, -1019.9).is_ok());
        assert!(check_value(Quantity::Orp, CalPoint::Single, 1020.0).is_err());
        assert!(check_value(Quantity::Temperature, CalPoint::Single, -126.0).is_ok());
        assert!(check_value(Quantity::Temperature, CalPoint::Single, 1254.1).is_err());
        assert!(check_value(Quantity::Temperature, CalPoint::Single, f64::INFINITY).is_err());
    }

    #[test]
    fn the_command_line_words_parse_or_name_the_argument_at_fault() {
        let ok = |p, q, v| parse_calibration(p, q, v).unwrap();
        assert_eq!(
            ok("ph", "mid", Some("7.00")),
            (Quantity::Ph, CalPoint::Mid, 7.0)
        );
        assert_eq!(
            ok("ec", "dry", None),
            (Quantity::Conductivity, CalPoint::Dry, 0.0)
        );
        assert_eq!(
            ok("ec", "12880", None),
            (Quantity::Conductivity, CalPoint::Single, 12880.0)
        );
        assert_eq!(
            ok("ec", "high", Some("80000")),
            (Quantity::Conductivity, CalPoint::High, 80000.0)
        );
        assert_eq!(
            ok("orp", "-50", None),
            (Quantity::Orp, CalPoint::Single, -50.0)
        );
        assert_eq!(
            ok("orp", "single", Some("225")),
            (Quantity::Orp, CalPoint::Single, 225.0)
        );
        assert_eq!(
            ok("do", "atmospheric", None),
            (Quantity::DissolvedOxygen, CalPoint::Atmospheric, 0.0)
        );
        let err = |p, q, v| parse_calibration(p, q, v).unwrap_err();
        assert!(err("chlorine", "mid", Some("7")).starts_with("PROBE \"chlorine\""));
        assert_eq!(
            err("ph", "dry", None),
            "POINT \"dry\": ph has no calibration point dry; its points: mid, low, high"
        );
        assert!(err("ph", "7.00", None).starts_with("POINT \"7.00\": ph needs a point"));
        assert!(err("ph", "mid", None).starts_with("VALUE: ph mid needs the standard's value"));
        assert_eq!(
            err("ph", "mid", Some("seven")),
            "VALUE \"seven\": not a number"
        );
        assert_eq!(
            err("ph", "mid", Some("15")),
            "VALUE 15 is out of range: a pH standard is 0 to 14 pH"
        );
        assert!(err("ec", "0", None).starts_with("POINT 0 is out of range"));
        assert!(err("ec", "dry", Some("3")).starts_with("VALUE \"3\": ec dry takes no value"));
        assert!(err("rtd", "1e3", None).starts_with("POINT \"1e3\": not a calibration point"));
        assert!(err("orp", "225", Some("5")).starts_with("VALUE \"5\""));
        assert!(err("do", "mid", None).starts_with("POINT \"mid\": do has no calibration point"));
    }

    #[test]
    fn a_step_is_described_as_it_is_typed() {
        assert_eq!(describe(Quantity::Ph, CalPoint::Mid, 7.0), "ph mid 7");
        assert_eq!(describe(Quantity::Orp, CalPoint::Single, 225.0), "orp 225");
        assert_eq!(
            describe(Quantity::Conductivity, CalPoint::Dry, 0.0),
            "ec dry"
        );
    }
}
