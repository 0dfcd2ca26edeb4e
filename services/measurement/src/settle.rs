//! The settling rule's arithmetic: a least-squares line through a window of readings.

/// The line fit of one window of readings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineFit {
    /// Valid readings fitted.
    pub n: usize,
    /// The fit's value at the window's end (its last reading's time), in the unit.
    pub value_at_end: f64,
    /// Mean of the readings, in the unit.
    pub mean: f64,
    /// Slope, unit per minute.
    pub slope_per_min: f64,
    /// Standard deviation of the readings about the line (n − 2 degrees of freedom; about the
    /// mean, n − 1, with fewer than three readings), in the unit.
    pub spread: f64,
    /// Standard deviation of the readings about their mean (n − 1), in the unit.
    pub spread_about_mean: f64,
}

/// Fits `value = a + b·(t − t_end)` to the `(t_s, value)` points (time in s, any origin):
/// `None` without a point. With one point the slope is 0 and the spreads 0; with two, the
/// line goes through both and the spread about it is the spread about the mean (a line
/// through two points has no residual to judge).
pub fn fit(points: impl Iterator<Item = (f64, f64)> + Clone) -> Option<LineFit> {
    let mut n = 0usize;
    let (mut st, mut sv) = (0.0, 0.0);
    let mut t_end = f64::NEG_INFINITY;
    for (t, v) in points.clone() {
        n += 1;
        st += t;
        sv += v;
        t_end = t_end.max(t);
    }
    if n == 0 {
        return None;
    }
    let nf = n as f64;
    let (tm, vm) = (st / nf, sv / nf);
    let (mut stt, mut stv, mut svv) = (0.0, 0.0, 0.0);
    for (t, v) in points.clone() {
        let (dt, dv) = (t - tm, v - vm);
        stt += dt * dt;
        stv += dt * dv;
        svv += dv * dv;
    }
    let spread_about_mean = if n > 1 {
        (svv / (nf - 1.0)).sqrt()
    } else {
        0.0
    };
    let b = if stt > 0.0 { stv / stt } else { 0.0 };
    let value_at_end = vm + b * (t_end - tm);
    let spread = if n > 2 {
        let mut ss = 0.0;
        for (t, v) in points {
            let r = v - (vm + b * (t - tm));
            ss += r * r;
        }
        (ss / (nf - 2.0)).sqrt()
    } else {
        spread_about_mean
    };
    Some(LineFit {
        n,
        value_at_end,
        mean: vm,
        slope_per_min: b * 60.0,
        spread,
        spread_about_mean,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_is_fitted_exactly_and_its_end_value_is_the_last_point() {
        let pts: Vec<(f64, f64)> = (0..10)
            .map(|i| (2.0 * i as f64, 5.0 + 0.5 * i as f64))
            .collect();
        let f = fit(pts.iter().copied()).unwrap();
        assert_eq!(f.n, 10);
        // 0.5 per 2 s = 15 per minute.
        assert!((f.slope_per_min - 15.0).abs() < 1e-9, "{f:?}");
        assert!((f.value_at_end - 9.5).abs() < 1e-9);
        assert!((f.mean - 7.25).abs() < 1e-9);
        assert!(f.spread < 1e-9);
        assert!(f.spread_about_mean > 1.0);
    }

    #[test]
    fn the_spread_about_the_line_is_the_noise() {
        // Alternating ±1 about a flat line: residual sd = sqrt(n/(n−2)) for n points.
        let pts: Vec<(f64, f64)> = (0..8)
            .map(|i| (i as f64, if i % 2 == 0 { 1.0 } else { -1.0 }))
            .collect();
        let f = fit(pts.iter().copied()).unwrap();
        assert!(f.slope_per_min.abs() < 60.0 * 0.3, "{f:?}");
        assert!(f.spread > 0.9 && f.spread < 1.3, "{f:?}");
    }

    #[test]
    fn one_and_two_points_and_none() {
        assert!(fit(std::iter::empty()).is_none());
        let f = fit([(3.0, 4.0)].into_iter()).unwrap();
        assert_eq!(
            (f.n, f.value_at_end, f.slope_per_min, f.spread),
            (1, 4.0, 0.0, 0.0)
        );
        let f = fit([(0.0, 1.0), (1.0, 3.0)].into_iter()).unwrap();
        assert!((f.value_at_end - 3.0).abs() < 1e-12);
        assert!((f.slope_per_min - 120.0).abs() < 1e-9);
        assert!((f.spread - f.spread_about_mean).abs() < 1e-12);
    }
}
