//! Integration tests of the route-map format: examples, errors, geometry, robustness.

mod bounds;
mod epanet;
mod errors;
mod examples;
mod fuzz;
mod geometry;
mod limits;
mod plan;

/// 1-based number of the first line of `text` that contains `needle`.
pub fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("{needle:?} not in the text"))
        + 1
}

/// 1-based line of the `n`-th (0-based) line containing `needle`.
pub fn nth_line_of(text: &str, needle: &str, n: usize) -> usize {
    text.lines()
        .enumerate()
        .filter(|(_, l)| l.contains(needle))
        .nth(n)
        .unwrap_or_else(|| panic!("{needle:?} occurs fewer than {} times", n + 1))
        .0
        + 1
}

/// Asserts two lengths agree to 1 µm.
#[track_caller]
pub fn close(actual: f64, expected: f64) {
    assert!(
        (actual - expected).abs() < 1e-6,
        "got {actual}, expected {expected}"
    );
}
