//! The sans-IO measurement at a stop: fed the navigator's `MeasureEvent`s, the probes'
//! readings and the pressure samples with their own stamps, it decides each quantity's value
//! by the settling rule and says where the stop's measurement stands. No bus, no clock: the
//! caller passes the times (and the calibration record, read by the caller).

use std::collections::VecDeque;

use pipebot_config::{ProbeCalibrations, ProbesConfig};
use pipebot_msgs::{
    FixedStr, Header, MEAS_FLAG_CAL_STALE, MEAS_FLAG_FAULTS_SEEN, MEAS_FLAG_NO_READING,
    MEAS_FLAG_NOT_CALIBRATED, MEAS_FLAG_OUT_OF_CAL_RANGE, MEAS_FLAG_SETTLED,
    MEAS_FLAG_TEMP_COMPENSATED, MEAS_FLAG_TIMED_OUT, MeasureEvent, Measurement, MeasurementState,
    MeasurementStatus, MissionStatus, PROBE_FLAG_TEMP_COMPENSATED, PressureSample, ProbeReading,
    ProbeStatus, Quantity,
};

use crate::settle::{LineFit, fit};

/// Readings one quantity's window holds at most. At the probes' 2 s cycle that is 1024 s,
/// more than the longest window `probes.settle_window_s` allows (600 s); the pressure's
/// 10 Hz fills it in 51.2 s, so a longer window judges the pressure on its last 512 samples.
/// A reading pushed out of a full buffer is counted ([`MeasurementCounts::evicted`]).
pub const MAX_WINDOW_SAMPLES: usize = 512;

/// `Measurement::calibration_age_days` when there is no calibration (or no calibration to
/// have: the pressure).
pub const NO_CALIBRATION_AGE: u16 = 65535;

const NS_PER_S: f64 = 1e9;

/// The settling rule and what is measured, from `[probes]`.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasurementParams {
    /// Measure at the stops at all (`probes.enabled`).
    pub enabled: bool,
    /// The quantities measured at each stop, in [`Quantity`] order (the fitted circuits, and
    /// the pressure when a transducer is wired).
    pub quantities: Vec<Quantity>,
    /// The window the slope and spread are judged over, s.
    pub window_s: f64,
    /// Valid readings the window must hold.
    pub min_samples: u32,
    /// A quantity not settled this long after the dwell's start is timed out, s.
    pub timeout_s: f64,
    /// Largest |slope| per minute, pH, ORP, EC, DO, temperature.
    pub slope_per_min: [f64; 5],
    /// Largest spread about the line fit, same order.
    pub spread: [f64; 5],
    /// A calibration older than this is stale, days.
    pub calibration_max_age_days: u32,
}

impl MeasurementParams {
    /// The rule of `[probes]` (unknown circuit keys are the configuration check's to refuse;
    /// here they are skipped).
    pub fn from_config(p: &ProbesConfig) -> Self {
        let mut quantities: Vec<Quantity> = Quantity::ALL
            .iter()
            .copied()
            .filter(|q| *q != Quantity::Pressure && p.fitted.iter().any(|k| k == q.key()))
            .collect();
        if p.pressure {
            quantities.push(Quantity::Pressure);
        }
        Self {
            enabled: p.enabled,
            quantities,
            window_s: p.settle_window_s,
            min_samples: p.settle_min_samples,
            timeout_s: p.settle_timeout_s,
            slope_per_min: p.settle_slope_per_min,
            spread: p.settle_spread,
            calibration_max_age_days: p.calibration_max_age_days,
        }
    }
}

/// What the measurement took and left, since it was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MeasurementCounts {
    /// Stops whose measurement began.
    pub stops: u64,
    /// Of them, ended with every quantity settled or timed out.
    pub done: u64,
    /// Of them, cut short by the dwell's end.
    pub aborted: u64,
    /// Readings and pressure samples taken into a window (faults included).
    pub taken: u64,
    /// Arrived with no stop being measured (between stops: not an error).
    pub idle: u64,
    /// Stamped before the dwell's start (the probe was still moving through other water).
    pub before_start: u64,
    /// Of a quantity that was already decided (settled or timed out) at this stop.
    pub after_decided: u64,
    /// Of a quantity not measured here (not fitted), or with an unknown quantity or status
    /// code.
    pub not_measured: u64,
    /// Pushed out of a full window buffer ([`MAX_WINDOW_SAMPLES`]).
    pub evicted: u64,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    t_ns: u64,
    value: f64,
    valid: bool,
    compensated: bool,
}

/// What the calibration record says of one circuit, read at the stop's start.
#[derive(Debug, Clone, Copy, Default)]
struct CalInfo {
    age_days: Option<u32>,
    /// Lowest and highest standard the circuit was calibrated with, when they span a range.
    span: Option<(f64, f64)>,
}

#[derive(Debug, Clone)]
struct Track {
    quantity: Quantity,
    buf: VecDeque<Entry>,
    faults: u32,
    cal_points: u8,
    cal: CalInfo,
    decided: Option<Measurement>,
}

impl Track {
    fn new(quantity: Quantity) -> Self {
        Self {
            quantity,
            buf: VecDeque::with_capacity(MAX_WINDOW_SAMPLES),
            faults: 0,
            cal_points: 255,
            cal: CalInfo::default(),
            decided: None,
        }
    }

    fn reset(&mut self, cal: CalInfo) {
        self.buf.clear();
        self.faults = 0;
        self.cal_points = 255;
        self.cal = cal;
        self.decided = None;
    }

    fn settled(&self) -> bool {
        self.decided
            .is_some_and(|m| m.flags & MEAS_FLAG_SETTLED != 0)
    }

    /// The valid readings of the window ending at `end_ns` (`window_ns` long).
    fn window(&self, end_ns: u64, window_ns: u64) -> impl Iterator<Item = &Entry> + Clone {
        let from = end_ns.saturating_sub(window_ns);
        self.buf
            .iter()
            .filter(move |e| e.valid && e.t_ns >= from && e.t_ns <= end_ns)
    }

    fn fit_window(&self, end_ns: u64, window_ns: u64) -> Option<LineFit> {
        fit(self
            .window(end_ns, window_ns)
            .map(move |e| ((e.t_ns as f64 - end_ns as f64) / NS_PER_S, e.value)))
    }
}

#[derive(Debug, Clone, Copy)]
struct Stop {
    event: MeasureEvent,
    mission_id: u32,
    config_name: FixedStr<16>,
}

/// Where the core stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    Measuring,
    Done,
    Aborted,
}

/// The measurement at the stops (see the crate docs for the rule).
#[derive(Debug, Clone)]
pub struct MeasurementCore {
    params: MeasurementParams,
    tracks: Vec<Track>,
    stop: Option<Stop>,
    phase: Phase,
    /// When the stop's measurement ended (Done or Aborted), ns.
    ended_ns: Option<u64>,
    mission_id: u32,
    config_count: Option<u32>,
    out: VecDeque<Measurement>,
    counts: MeasurementCounts,
    /// Bumped on every change of the status (state, settled count).
    generation: u64,
}

impl MeasurementCore {
    /// A core measuring by `params`, idle.
    pub fn new(params: MeasurementParams) -> Self {
        let tracks = params.quantities.iter().map(|&q| Track::new(q)).collect();
        Self {
            params,
            tracks,
            stop: None,
            phase: Phase::Idle,
            ended_ns: None,
            mission_id: 0,
            config_count: None,
            out: VecDeque::new(),
            counts: MeasurementCounts::default(),
            generation: 0,
        }
    }

    /// The rule in use.
    pub fn params(&self) -> &MeasurementParams {
        &self.params
    }

    /// What was taken and left so far.
    pub fn counts(&self) -> MeasurementCounts {
        self.counts
    }

    /// Changes with every change of [`MeasurementCore::status`]'s state or settled count.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Whether a stop is being measured.
    pub fn measuring(&self) -> bool {
        self.phase == Phase::Measuring
    }

    /// The navigator's mission status: the mission id and the configuration count (which
    /// names B) the measurements carry.
    pub fn on_mission(&mut self, status: &MissionStatus) {
        self.mission_id = status.mission_id;
        self.config_count = Some(status.config_count);
    }

    /// A `MeasureEvent` from the navigator. At a dwell's start (`started` = 1) with a
    /// measurement named, the stop's measurement begins; `calibrations` is the probes'
    /// calibration record as read now and `now_unix_s` the wall clock, for the calibrations'
    /// ages. At the dwell's end (0) a measurement still running is cut short: what is not
    /// settled is published timed out, and the state is Aborted.
    pub fn on_measure(
        &mut self,
        event: &MeasureEvent,
        calibrations: &ProbeCalibrations,
        now_unix_s: u64,
    ) {
        let t = event.header.stamp_ns;
        if event.started == 0 {
            let ours = self
                .stop
                .is_some_and(|s| s.event.config_index == event.config_index);
            if ours && self.phase == Phase::Measuring {
                self.finish_all(t);
                self.end(Phase::Aborted, t);
            } else if ours {
                // Done before the dwell ended: no stop is being measured any more.
                self.set_phase(Phase::Idle);
            }
            return;
        }
        if !self.params.enabled || event.measure.as_str().is_empty() || self.tracks.is_empty() {
            return;
        }
        if self.phase == Phase::Measuring {
            // The last dwell's end never came: it is over now.
            self.finish_all(t);
            self.end(Phase::Aborted, t);
        }
        let config_name = match self.config_count {
            Some(n) if event.config_index == n => FixedStr::new("B"),
            Some(_) => FixedStr::new(&format!("CT{}", event.config_index.saturating_add(1))),
            None => FixedStr::default(),
        };
        self.stop = Some(Stop {
            event: *event,
            mission_id: self.mission_id,
            config_name,
        });
        for tr in &mut self.tracks {
            let cal = if tr.quantity == Quantity::Pressure {
                CalInfo::default()
            } else {
                cal_info(calibrations, tr.quantity, now_unix_s)
            };
            tr.reset(cal);
        }
        self.counts.stops += 1;
        self.ended_ns = None;
        self.set_phase(Phase::Measuring);
    }

    /// One probe reading (`pipebot/probe/reading`).
    pub fn on_reading(&mut self, r: &ProbeReading) {
        let (Some(q), Some(status)) = (r.quantity.get(), r.status.get()) else {
            self.counts.not_measured += 1;
            return;
        };
        let valid = status == ProbeStatus::Ok && r.value.is_finite();
        let entry = Entry {
            t_ns: r.header.stamp_ns,
            value: r.value,
            valid,
            compensated: r.flags & PROBE_FLAG_TEMP_COMPENSATED != 0,
        };
        self.take(q, entry, valid.then_some(r.calibration_points));
    }

    /// One line-pressure sample (`pipebot/pressure`).
    pub fn on_pressure(&mut self, p: &PressureSample) {
        let Some(status) = p.status.get() else {
            self.counts.not_measured += 1;
            return;
        };
        let valid = status == ProbeStatus::Ok && p.pressure_kpa.is_finite();
        let entry = Entry {
            t_ns: p.header.stamp_ns,
            value: p.pressure_kpa,
            valid,
            compensated: false,
        };
        self.take(Quantity::Pressure, entry, None);
    }

    /// The time is `now_ns`: quantities not settled by the timeout are timed out.
    pub fn tick(&mut self, now_ns: u64) {
        if self.phase != Phase::Measuring {
            return;
        }
        let Some(stop) = self.stop else { return };
        let deadline = self.deadline_ns(&stop);
        if now_ns >= deadline {
            self.finish_all(deadline);
            self.end(Phase::Done, deadline);
        }
    }

    /// The next finished `Measurement`, oldest first.
    pub fn pop_measurement(&mut self) -> Option<Measurement> {
        self.out.pop_front()
    }

    /// Where the stop's measurement stands at `now_ns`.
    pub fn status(&self, now_ns: u64) -> MeasurementStatus {
        let state = match self.phase {
            Phase::Idle => MeasurementState::Idle,
            Phase::Measuring => MeasurementState::Measuring,
            Phase::Done => MeasurementState::Done,
            Phase::Aborted => MeasurementState::Aborted,
        };
        let (started_ns, config_index) = self.stop.map_or((0, u32::MAX), |s| {
            (s.event.header.stamp_ns, s.event.config_index)
        });
        let until = self.ended_ns.unwrap_or(now_ns);
        MeasurementStatus {
            header: Header {
                stamp_ns: now_ns,
                ..Header::default()
            },
            started_ns,
            config_index,
            settled: self.tracks.iter().filter(|t| t.settled()).count() as u8,
            total: self.tracks.len() as u8,
            state: state.into(),
            reserved: [0; 1],
            elapsed_s: if self.stop.is_some() {
                (until.saturating_sub(started_ns) as f64 / NS_PER_S) as f32
            } else {
                0.0
            },
            reserved2: [0; 12],
        }
    }

    fn deadline_ns(&self, stop: &Stop) -> u64 {
        stop.event
            .header
            .stamp_ns
            .saturating_add((self.params.timeout_s * NS_PER_S) as u64)
    }

    fn window_ns(&self) -> u64 {
        (self.params.window_s * NS_PER_S) as u64
    }

    fn set_phase(&mut self, phase: Phase) {
        if self.phase != phase {
            self.phase = phase;
            self.generation += 1;
        }
    }

    fn end(&mut self, phase: Phase, t_ns: u64) {
        match phase {
            Phase::Done => self.counts.done += 1,
            Phase::Aborted => self.counts.aborted += 1,
            _ => {}
        }
        self.ended_ns = Some(t_ns);
        self.set_phase(phase);
    }

    fn take(&mut self, q: Quantity, entry: Entry, cal_points: Option<u8>) {
        if self.phase != Phase::Measuring {
            self.counts.idle += 1;
            return;
        }
        let Some(stop) = self.stop else { return };
        if entry.t_ns >= self.deadline_ns(&stop) {
            // The timeout came first: decide on what came before it.
            self.tick(entry.t_ns);
            self.counts.after_decided += 1;
            return;
        }
        if entry.t_ns < stop.event.header.stamp_ns {
            self.counts.before_start += 1;
            return;
        }
        let window_ns = self.window_ns();
        let Some(i) = self.tracks.iter().position(|t| t.quantity == q) else {
            self.counts.not_measured += 1;
            return;
        };
        let tr = &mut self.tracks[i];
        if tr.decided.is_some() {
            self.counts.after_decided += 1;
            return;
        }
        self.counts.taken += 1;
        if tr.buf.len() == MAX_WINDOW_SAMPLES {
            tr.buf.pop_front();
            self.counts.evicted += 1;
        }
        // Readings out of stamp order are not expected (one node publishes them in order);
        // one is kept where it belongs so the window stays sorted.
        let at = tr
            .buf
            .iter()
            .rposition(|e| e.t_ns <= entry.t_ns)
            .map_or(0, |p| p + 1);
        tr.buf.insert(at, entry);
        if !entry.valid {
            tr.faults += 1;
        } else if let Some(p) = cal_points {
            tr.cal_points = p;
        }
        // Readings older than one window before the newest are no longer needed.
        let newest = tr.buf.back().map_or(0, |e| e.t_ns);
        while tr
            .buf
            .front()
            .is_some_and(|e| e.t_ns < newest.saturating_sub(window_ns))
        {
            tr.buf.pop_front();
        }
        if entry.valid {
            self.judge(i, newest);
        }
    }

    /// Applies the settling rule to track `i`'s window ending at `end_ns`.
    fn judge(&mut self, i: usize, end_ns: u64) {
        let Some(stop) = self.stop else { return };
        let window_ns = self.window_ns();
        let start = stop.event.header.stamp_ns;
        // The whole window lies within the dwell.
        if end_ns.saturating_sub(start) < window_ns {
            return;
        }
        let tr = &self.tracks[i];
        let Some(f) = tr.fit_window(end_ns, window_ns) else {
            return;
        };
        if f.n < self.params.min_samples.max(3) as usize {
            return;
        }
        let ok = match probe_index(tr.quantity) {
            Some(k) => {
                f.slope_per_min.abs() <= self.params.slope_per_min[k]
                    && f.spread <= self.params.spread[k]
            }
            // The pressure: the window full of valid samples is the measurement (see the
            // crate docs); its spread is reported, not judged.
            None => true,
        };
        if ok {
            let m = self.measurement(i, end_ns, Some(f), MEAS_FLAG_SETTLED);
            self.decide(i, m);
            if self.tracks.iter().all(|t| t.decided.is_some()) {
                self.end(Phase::Done, end_ns);
            }
        }
    }

    /// Decides every quantity not yet decided at `t_ns` (timeout or the dwell's end): its
    /// last window's value, flagged timed out.
    fn finish_all(&mut self, t_ns: u64) {
        let window_ns = self.window_ns();
        for i in 0..self.tracks.len() {
            let tr = &self.tracks[i];
            if tr.decided.is_some() {
                continue;
            }
            // The window ends at the last valid reading before `t_ns`.
            let last_valid = tr
                .buf
                .iter()
                .rev()
                .find(|e| e.valid && e.t_ns <= t_ns)
                .map(|e| e.t_ns);
            let m = match last_valid {
                Some(end) => {
                    let f = tr.fit_window(end, window_ns);
                    let mut m = self.measurement(i, end, f, MEAS_FLAG_TIMED_OUT);
                    m.header.stamp_ns = t_ns;
                    m.settling_s = self.secs_since_start(t_ns);
                    m
                }
                None => {
                    let mut m = self.measurement(i, t_ns, None, MEAS_FLAG_TIMED_OUT);
                    m.flags |= MEAS_FLAG_NO_READING;
                    m
                }
            };
            self.decide(i, m);
        }
    }

    fn secs_since_start(&self, t_ns: u64) -> f32 {
        let start = self.stop.map_or(t_ns, |s| s.event.header.stamp_ns);
        (t_ns.saturating_sub(start) as f64 / NS_PER_S) as f32
    }

    fn decide(&mut self, i: usize, m: Measurement) {
        let was = self.tracks.iter().filter(|t| t.settled()).count();
        self.tracks[i].decided = Some(m);
        self.out.push_back(m);
        if self.tracks.iter().filter(|t| t.settled()).count() != was {
            self.generation += 1;
        }
    }

    /// The measurement of track `i` whose window ends at `end_ns`, fitted as `f`.
    fn measurement(&self, i: usize, end_ns: u64, f: Option<LineFit>, flags: u16) -> Measurement {
        let tr = &self.tracks[i];
        let stop = self.stop.expect("a stop is being measured");
        let window_ns = self.window_ns();
        let mut flags = flags;
        let (value, spread, slope, n) = match f {
            Some(f) if tr.quantity == Quantity::Pressure => {
                (f.mean, f.spread_about_mean, f.slope_per_min, f.n)
            }
            // A line needs three points; with fewer the mean stands for the value.
            Some(f) if f.n < 3 => (f.mean, f.spread_about_mean, f.slope_per_min, f.n),
            Some(f) => (f.value_at_end, f.spread, f.slope_per_min, f.n),
            None => (0.0, 0.0, 0.0, 0),
        };
        if tr.faults > 0 {
            flags |= MEAS_FLAG_FAULTS_SEEN;
        }
        let mut window = tr.window(end_ns, window_ns).peekable();
        if tr.quantity != Quantity::Pressure
            && window.peek().is_some()
            && window.all(|e| e.compensated)
        {
            flags |= MEAS_FLAG_TEMP_COMPENSATED;
        }
        let mut age = NO_CALIBRATION_AGE;
        if tr.quantity != Quantity::Pressure {
            match tr.cal.age_days {
                None => flags |= MEAS_FLAG_NOT_CALIBRATED,
                Some(d) => {
                    age = d.min(u32::from(NO_CALIBRATION_AGE - 1)) as u16;
                    if d > self.params.calibration_max_age_days {
                        flags |= MEAS_FLAG_CAL_STALE;
                    }
                }
            }
            if tr.cal_points == 0 {
                flags |= MEAS_FLAG_NOT_CALIBRATED;
            }
            if let Some((lo, hi)) = tr.cal.span
                && n > 0
                && !(lo..=hi).contains(&value)
            {
                flags |= MEAS_FLAG_OUT_OF_CAL_RANGE;
            }
        }
        Measurement {
            header: Header {
                stamp_ns: end_ns,
                ..Header::default()
            },
            value,
            arc_length_m: stop.event.arc_length_m,
            std_m: stop.event.std_m,
            started_ns: stop.event.header.stamp_ns,
            settling_s: self.secs_since_start(end_ns),
            spread: spread as f32,
            slope_per_min: slope as f32,
            config_index: stop.event.config_index,
            mission_id: stop.mission_id,
            calibration_age_days: age,
            samples: n.min(usize::from(u16::MAX)) as u16,
            flags,
            quantity: tr.quantity.into(),
            reserved: [0; 5],
            config_name: stop.config_name,
        }
    }
}

/// The index of a probe's quantity in the rule's per-quantity arrays; `None`: the pressure.
fn probe_index(q: Quantity) -> Option<usize> {
    match q {
        Quantity::Ph => Some(0),
        Quantity::Orp => Some(1),
        Quantity::Conductivity => Some(2),
        Quantity::DissolvedOxygen => Some(3),
        Quantity::Temperature => Some(4),
        Quantity::Pressure => None,
    }
}

/// The calibration record of `q`'s circuit: its age, and the span of its standards. The pH's
/// mid/low/high and the EC's dry (0 µS/cm) and wet points span a range; the ORP's and the
/// RTD's single point only offsets a factory slope, and the DO's air and zero points span
/// 0 … 100 % saturation whatever the temperature, so those are never out of range. A span
/// needs two different standards.
fn cal_info(record: &ProbeCalibrations, q: Quantity, now_unix_s: u64) -> CalInfo {
    let key = q.key();
    let age_days = record.age_days(key, now_unix_s);
    let span = match (q, record.circuits.get(key)) {
        (Quantity::Ph | Quantity::Conductivity, Some(c)) if age_days.is_some() => {
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            for s in &c.standards {
                let v = if s.point == "dry" { 0.0 } else { s.value };
                if v.is_finite() {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
            }
            (hi > lo).then_some((lo, hi))
        }
        _ => None,
    };
    CalInfo { age_days, span }
}
