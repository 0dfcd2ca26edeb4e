//! Diagnostics of a TOML file, whatever it describes: problems collected with their byte
//! span and placed by line and column at the end, the list cut to the first
//! `MAX_DIAGNOSTICS` in file order (the rest counted), and the words messages are made of
//! (quoted user input, numbers as written, type names, spelling distance for "did you
//! mean").

use std::ops::Range;

use toml::de::DeValue;

use super::Parser;
use crate::error::{Diagnostic, ErrorKind, LineIndex, MAX_DIAGNOSTICS};

impl<'t> Parser<'t> {
    pub(super) fn push(
        &mut self,
        span: &Range<usize>,
        key: &str,
        kind: ErrorKind,
        message: impl AsRef<str>,
    ) {
        if self.counted_only(span) {
            return;
        }
        let offset = span.start.min(self.text.len());
        // Placed (line, column) in `finish`, only if kept.
        self.diags.push(Diagnostic {
            origin: self.origin.to_string(),
            line: 0,
            column: 0,
            offset,
            key: key.to_string(),
            kind,
            message: one_line(message.as_ref()),
        });
        if self.diags.len() >= 2 * MAX_DIAGNOSTICS {
            self.keep_first();
        }
    }

    /// Keeps the first `MAX_DIAGNOSTICS` problems in file order and counts the rest. The sort
    /// is stable and those kept were pushed before any newer one, so the result is the same as
    /// sorting every problem once and cutting the list.
    pub(super) fn keep_first(&mut self) {
        self.diags.sort_by_key(|d| d.offset);
        if self.diags.len() > MAX_DIAGNOSTICS {
            self.first_dropped = self.first_dropped.min(self.diags[MAX_DIAGNOSTICS].offset);
            self.dropped += self.diags.len() - MAX_DIAGNOSTICS;
            self.diags.truncate(MAX_DIAGNOSTICS);
            self.cutoff = self.diags[MAX_DIAGNOSTICS - 1].offset;
        }
    }

    /// Counts, without recording, a problem at `span` that the list of the first
    /// `MAX_DIAGNOSTICS` has no room for; its caller then need not build the message.
    pub(super) fn counted_only(&mut self, span: &Range<usize>) -> bool {
        let offset = span.start.min(self.text.len());
        if offset < self.cutoff {
            return false;
        }
        self.dropped += 1;
        self.first_dropped = self.first_dropped.min(offset);
        true
    }

    /// The problems to report, in file order, placed by line and column; when some were left
    /// out, one last line counts them.
    pub(super) fn finish(mut self) -> Vec<Diagnostic> {
        self.keep_first();
        if self.dropped > 0 {
            let more = if self.dropped == 1 {
                "problem"
            } else {
                "problems"
            };
            self.diags.push(Diagnostic {
                origin: self.origin.to_string(),
                line: 0,
                column: 0,
                offset: self.first_dropped,
                key: String::new(),
                kind: ErrorKind::TooManyProblems,
                message: format!(
                    "… and {} more {more}; only the first {MAX_DIAGNOSTICS} are listed",
                    self.dropped
                ),
            });
        }
        let lines = LineIndex::new(self.text);
        for d in &mut self.diags {
            (d.line, d.column) = lines.line_col(self.text, d.offset);
        }
        self.diags
    }
}

pub(super) fn type_name(v: &DeValue<'_>) -> &'static str {
    match v {
        DeValue::String(_) => "a string",
        DeValue::Integer(_) => "an integer",
        DeValue::Float(_) => "a float",
        DeValue::Boolean(_) => "a boolean",
        DeValue::Datetime(_) => "a date-time",
        DeValue::Array(_) => "an array",
        DeValue::Table(_) => "a table",
    }
}

/// Messages stay on one line whatever the input holds.
pub(super) fn one_line(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .collect()
}

/// A user-supplied word, quoted and escaped for a message.
pub(super) fn quoted(s: &str) -> String {
    let short: String = s.chars().take(60).collect();
    let ellipsis = if short.len() < s.len() { "…" } else { "" };
    format!("`{}{}`", short.escape_debug(), ellipsis)
}

pub(super) fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = if ca == cb {
                prev
            } else {
                1 + prev.min(cur).min(row[j])
            };
            prev = cur;
        }
    }
    row[b.len()]
}

/// A number for a message: as written for ordinary values, rounded to 6 significant digits
/// when computed, in exponent form when huge or tiny.
pub(super) fn n(x: f64) -> String {
    let a = x.abs();
    if a != 0.0 && !(1e-4..1e7).contains(&a) {
        let shortest = format!("{x:e}");
        if shortest.len() <= 12 {
            return shortest;
        }
        // A computed value (1e308 D × 0.3556 m): 6 significant digits.
        let rounded = format!("{x:.5e}");
        return match rounded.split_once('e') {
            Some((mantissa, exp)) if mantissa.contains('.') => {
                let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
                format!("{mantissa}e{exp}")
            }
            _ => rounded,
        };
    }
    let plain = format!("{x}");
    if plain.len() <= 10 {
        return plain;
    }
    let digits = (5 - a.log10().floor() as i32).clamp(0, 10) as usize;
    let rounded = format!("{x:.digits$}");
    let trimmed = rounded.trim_end_matches('0').trim_end_matches('.');
    trimmed.to_string()
}

pub(super) fn fmt_list(words: &[&str]) -> String {
    words.join(", ")
}
