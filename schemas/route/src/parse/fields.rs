//! Typed reads of a TOML table's values: a number or a string that is absent, of the wrong
//! type ("expected a number …, found a string") or usable, required and optional keys, and
//! the "missing key" message (left out when a misspelt key was reported instead).

use std::ops::Range;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

use super::Parser;
use super::diagnostics::{levenshtein, type_name};
use crate::error::ErrorKind;

/// A value read from a table: absent, present but unusable (an error was recorded), or usable.
pub(super) enum Field<T> {
    Absent,
    Bad,
    Got(T, Range<usize>),
}

/// A table being read, with its header span and key path.
pub(super) struct Tbl<'a, 't> {
    pub(super) table: &'a DeTable<'t>,
    pub(super) span: Range<usize>,
    pub(super) path: String,
    /// The keys this table may hold (once its kind is known).
    pub(super) allowed: &'static [&'static str],
}

impl<'a, 't> Tbl<'a, 't> {
    pub(super) fn get(&self, key: &str) -> Option<&'a Spanned<DeValue<'t>>> {
        self.table.get(key)
    }

    pub(super) fn key(&self, key: &str) -> String {
        if self.path.is_empty() {
            key.to_string()
        } else {
            format!("{}.{}", self.path, key)
        }
    }
}

impl<'t> Parser<'t> {
    pub(super) fn number(&mut self, t: &Tbl<'_, '_>, key: &str, what: &str) -> Field<f64> {
        let Some(v) = t.get(key) else {
            return Field::Absent;
        };
        let span = v.span();
        let parsed = match v.get_ref() {
            DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix())
                .map(|x| x as f64)
                .ok()
                .or_else(|| {
                    (i.radix() == 10)
                        .then(|| i.as_str().parse::<f64>().ok())
                        .flatten()
                }),
            DeValue::Float(f) => f.as_str().parse::<f64>().ok(),
            other => {
                let found = type_name(other);
                self.push(
                    &span,
                    &t.key(key),
                    ErrorKind::WrongType,
                    format!("expected a number ({what}), found {found}"),
                );
                return Field::Bad;
            }
        };
        match parsed {
            Some(x) if x.is_finite() => Field::Got(x, span),
            _ => {
                self.push(
                    &span,
                    &t.key(key),
                    ErrorKind::OutOfRange,
                    format!("expected a finite number ({what})"),
                );
                Field::Bad
            }
        }
    }

    pub(super) fn string(&mut self, t: &Tbl<'_, '_>, key: &str, what: &str) -> Field<String> {
        let Some(v) = t.get(key) else {
            return Field::Absent;
        };
        match v.get_ref() {
            DeValue::String(s) => Field::Got(s.to_string(), v.span()),
            other => {
                let found = type_name(other);
                self.push(
                    &v.span(),
                    &t.key(key),
                    ErrorKind::WrongType,
                    format!("expected a string ({what}), found {found}"),
                );
                Field::Bad
            }
        }
    }

    pub(super) fn missing(&mut self, t: &Tbl<'_, '_>, key: &str, what: &str) {
        // A misspelt key is reported as unknown, with the suggestion; once is enough.
        let misspelt = t.table.iter().any(|(k, _)| {
            let k: &str = k.get_ref();
            !t.allowed.contains(&k) && levenshtein(k, key) <= 2
        });
        if !misspelt {
            self.report_missing(t, key, what);
        }
    }

    pub(super) fn report_missing(&mut self, t: &Tbl<'_, '_>, key: &str, what: &str) {
        let span = t.span.clone();
        self.push(
            &span,
            &t.key(key),
            ErrorKind::MissingKey,
            format!("missing key `{key}`: {what}"),
        );
    }

    pub(super) fn required_number(
        &mut self,
        t: &Tbl<'_, '_>,
        key: &str,
        what: &str,
    ) -> Option<(f64, Range<usize>)> {
        match self.number(t, key, what) {
            Field::Got(x, span) => Some((x, span)),
            Field::Bad => None,
            Field::Absent => {
                self.missing(t, key, what);
                None
            }
        }
    }

    pub(super) fn optional_number(
        &mut self,
        t: &Tbl<'_, '_>,
        key: &str,
        what: &str,
        default: f64,
    ) -> Option<(f64, Range<usize>)> {
        match self.number(t, key, what) {
            Field::Got(x, span) => Some((x, span)),
            Field::Bad => None,
            Field::Absent => Some((default, t.span.clone())),
        }
    }

    /// Records an out-of-range error unless `ok`; returns `ok`.
    pub(super) fn ensure(
        &mut self,
        ok: bool,
        span: &Range<usize>,
        key: String,
        message: String,
    ) -> bool {
        if !ok {
            self.push(span, &key, ErrorKind::OutOfRange, message);
        }
        ok
    }

    /// Free text (`note`, `name`): any string.
    pub(super) fn text_field(&mut self, t: &Tbl<'_, '_>, key: &str) -> Option<String> {
        match self.string(t, key, "free text") {
            Field::Got(s, _) => Some(s),
            _ => None,
        }
    }
}
