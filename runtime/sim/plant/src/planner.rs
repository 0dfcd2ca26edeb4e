//! Energy and range planner: what a mission along a route map costs in current, power, time
//! and charge, and how far one battery charge takes the robot (the paper's section 3.3).
//!
//! Per segment, at the mission speed v in a flow u (+ along travel), diameter D, slope α:
//!
//! ```text
//! drag          F_d = −table3(v − u)                     (drag.rs; + resists)
//! gravity       F_g = m g sin α                          (A.3)
//! rolling       F_r = 3 c_rr N(D)                        (arms.rs; N the spring preload)
//! per wheel     F_w = (F_d + F_g + F_r) / 3              (A.3 with F_1 = F_2 = F_3)
//! motor         i = F_w R_w / (η n k_t),  V_m = R_m i + k_e n v / R_w      (A.1, A.2)
//! bridge        duty = min(1, (V_m + V_drop) / V_t): the battery sees duty·i per motor
//! battery       I_b = (3·duty·V_t·i + P_e) / V_t,  V_t = V_nom − R_int I_b
//! ```
//!
//! A braking need (F_w < 0) returns nothing to the battery. Time is length / v plus the dwell at
//! each configuration (electronics only); the charge is I_b × time. The inspection distance is
//! the length one full charge (capacity, Ah) covers at the route's charge per metre; a route is
//! feasible when its charge stays within the capacity less the reserve fraction, every segment's
//! speed is reachable with the battery's voltage (else `max_speed_m_s` says what is) and every
//! wheel's force is within its traction limit. The paper's worst case (20 in, 0.5 m/s against
//! 0.7 m/s, electronics left out) gives 25.9 N of drag, 8.7 N + rolling per wheel, about 1.45 A
//! and 3 h: about 5300 m (paper: 1.41 A, 3 h, 5400 m).

use std::fmt;

use pipebot_config::{BatteryConfig, Config};
use pipebot_plant_api::STANDARD_GRAVITY;
use pipebot_route::{INCH_M, RouteMap, Segment};
use serde::Serialize;

use crate::arms::ArmParams;
use crate::drag::DragModel;
use crate::motor::GearMotorParams;

/// Inputs of a plan: the mission, the overrides of the route's values, the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanParams {
    /// Mission speed along the pipe, m/s (default 0.5, the paper's worst case).
    pub speed_m_s: f64,
    /// Flow speed for every segment, m/s, + along travel (against the flow: negative);
    /// `None`: each segment's own.
    pub flow_m_s: Option<f64>,
    /// Pipe diameter for every segment, m; `None`: each segment's own (14 in for
    /// [`plan_uniform`]).
    pub diameter_m: Option<f64>,
    /// Battery capacity, Ah; `None`: the battery's.
    pub battery_ah: Option<f64>,
    /// Electronics' draw, W; `None`: the battery configuration's.
    pub electronics_w: Option<f64>,
    /// The battery (`[battery]`).
    pub battery: BatteryConfig,
    /// Robot mass, kg.
    pub mass_kg: f64,
    /// The gear motors.
    pub motor: GearMotorParams,
    /// The arms and wheel contact.
    pub arms: ArmParams,
    /// The drag curve.
    pub drag: DragModel,
}

impl Default for PlanParams {
    fn default() -> Self {
        Self::from_config(&Config::default())
    }
}

impl PlanParams {
    /// Battery, robot, motor (gear ratio, bridge drop) from a configuration; no overrides,
    /// speed 0.5 m/s.
    pub fn from_config(config: &Config) -> Self {
        Self {
            speed_m_s: 0.5,
            flow_m_s: None,
            diameter_m: None,
            battery_ah: None,
            electronics_w: None,
            battery: config.battery.clone(),
            mass_kg: config.robot.mass_kg,
            motor: GearMotorParams::from_config(config),
            arms: ArmParams::from_robot(&config.robot),
            drag: DragModel::default(),
        }
    }

    /// Battery capacity in use, Ah.
    pub fn capacity_ah(&self) -> f64 {
        self.battery_ah.unwrap_or(self.battery.capacity_ah)
    }

    /// Electronics' draw in use, W.
    pub fn electronics_load_w(&self) -> f64 {
        self.electronics_w.unwrap_or(self.battery.electronics_w)
    }
}

/// The cost of one segment of the route.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentPlan {
    /// Index of the segment in the route (0 first).
    pub index: usize,
    /// `straight`, `bend` or `tee`.
    pub kind: String,
    /// Arc length of its start, m.
    pub start_m: f64,
    /// Length, m.
    pub length_m: f64,
    /// Pipe diameter, m.
    pub diameter_m: f64,
    /// Inclination, degrees (+ uphill).
    pub inclination_deg: f64,
    /// Flow speed, m/s (+ along travel).
    pub flow_m_s: f64,
    /// Robot speed relative to the water, m/s.
    pub relative_speed_m_s: f64,
    /// Drag, N (+ resists the robot).
    pub drag_n: f64,
    /// Gravity along the slope, N (+ resists).
    pub gravity_n: f64,
    /// Rolling resistance of the three wheels, N.
    pub rolling_n: f64,
    /// Traction force each wheel must deliver, N.
    pub force_per_wheel_n: f64,
    /// Traction limit of each wheel (μ × preload), N.
    pub traction_limit_n: f64,
    /// Current of each motor, A.
    pub motor_current_a: f64,
    /// Current of the three motors, A (the paper's 1.41 A).
    pub current_a: f64,
    /// Voltage each motor needs, V.
    pub motor_voltage_v: f64,
    /// Battery current while driving, A (motors through the bridge duty, plus electronics).
    pub battery_current_a: f64,
    /// Battery terminal voltage while driving, V.
    pub battery_v: f64,
    /// Battery output power while driving, W.
    pub power_w: f64,
    /// Driving time, s.
    pub drive_s: f64,
    /// Dwell at the configuration, s (electronics only).
    pub dwell_s: f64,
    /// Driving plus dwell, s.
    pub duration_s: f64,
    /// Charge drawn, Ah.
    pub charge_ah: f64,
    /// Energy drawn at the terminals, Wh.
    pub energy_wh: f64,
    /// Whether the speed is reachable with the battery's voltage and the wheels' traction.
    pub speed_reachable: bool,
    /// Largest speed the battery's voltage and the traction allow here, m/s.
    pub max_speed_m_s: f64,
    /// Distance one full charge covers in these conditions, m.
    pub inspection_distance_m: f64,
}

/// A mission's plan: totals (or worst cases) and the rows per segment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanReport {
    /// Route name (`uniform` for [`plan_uniform`]).
    pub route: String,
    /// Mission speed, m/s.
    pub speed_m_s: f64,
    /// Route length, m (0 when none was given to [`plan_uniform`]).
    pub length_m: f64,
    /// Largest drag over the segments, N.
    pub drag_n: f64,
    /// Largest per-wheel force over the segments, N.
    pub force_per_wheel_n: f64,
    /// Largest three-motor current over the segments, A.
    pub current_a: f64,
    /// Largest battery current over the segments, A.
    pub battery_current_a: f64,
    /// Mean battery power over the mission, W.
    pub power_w: f64,
    /// Largest battery power over the segments, W.
    pub peak_power_w: f64,
    /// Mission time, s (for [`plan_uniform`] without a length: the time one charge lasts).
    pub duration_s: f64,
    /// Charge the mission draws, Ah.
    pub charge_ah: f64,
    /// Energy the mission draws, Wh.
    pub energy_wh: f64,
    /// Battery capacity, Ah.
    pub capacity_ah: f64,
    /// Charge available before the reserve, Ah.
    pub usable_ah: f64,
    /// Electronics' draw, W.
    pub electronics_w: f64,
    /// Time one charge lasts at the mission's mean current, s.
    pub endurance_s: f64,
    /// Distance one full charge covers at the mission's charge per metre, m.
    pub inspection_distance_m: f64,
    /// Fraction of the usable charge left at the end (negative: short), dimensionless.
    pub margin_fraction: f64,
    /// Whether the mission fits the usable charge and every segment is drivable.
    pub feasible: bool,
    /// Why it is not feasible (empty when it is).
    pub problems: Vec<String>,
    /// Per segment.
    pub segments: Vec<SegmentPlan>,
}

impl PlanReport {
    /// The report as one JSON object.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|_| "{}".to_owned())
    }
}

/// Conditions of one stretch of pipe.
#[derive(Debug, Clone, Copy)]
struct Stretch {
    length_m: f64,
    diameter_m: f64,
    inclination_deg: f64,
    flow_m_s: f64,
    dwell_s: f64,
}

/// Battery current, A, and terminal voltage, V, for a load of `motor_a` per motor needing
/// `motor_v` at the motor, plus the electronics.
fn battery_draw(p: &PlanParams, motor_a: f64, motor_v: f64) -> (f64, f64) {
    let b = &p.battery;
    let pe = p.electronics_load_w().max(0.0);
    let i_m = motor_a.max(0.0);
    let need = motor_v + p.motor.bridge_drop_v;
    let mut ib = 0.0;
    let mut vt = b.nominal_v;
    for _ in 0..30 {
        vt = (b.nominal_v - b.internal_resistance_ohm * ib).max(1e-3);
        let duty = (need / vt).clamp(0.0, 1.0);
        ib = 3.0 * duty * i_m + pe / vt;
    }
    (ib, vt)
}

fn motor_point(p: &PlanParams, st: &Stretch, v: f64) -> (f64, f64, f64, f64, f64) {
    let drag = p.drag.resisting_n(v - st.flow_m_s);
    let gravity = p.mass_kg * STANDARD_GRAVITY * st.inclination_deg.to_radians().sin();
    let rolling = 3.0 * p.arms.rolling_resistance_n(st.diameter_m);
    let per_wheel = (drag + gravity + rolling) / 3.0;
    let omega = v / p.arms.wheel_radius_m;
    let torque = per_wheel * p.arms.wheel_radius_m;
    (
        drag,
        gravity,
        rolling,
        per_wheel,
        p.motor.voltage_for(torque, omega),
    )
}

fn max_speed(p: &PlanParams, st: &Stretch) -> f64 {
    let limit = p.arms.traction_limit_n(st.diameter_m);
    let ok = |v: f64| {
        let (_, _, _, fw, vm) = motor_point(p, st, v);
        let i = p.motor.current_for_torque_a(fw * p.arms.wheel_radius_m);
        let (_, vt) = battery_draw(p, i, vm);
        fw <= limit && vm + p.motor.bridge_drop_v <= vt
    };
    if !ok(0.0) {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0, 5.0);
    if ok(hi) {
        return hi;
    }
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if ok(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

fn plan_stretch(
    p: &PlanParams,
    index: usize,
    kind: &str,
    start_m: f64,
    st: Stretch,
) -> SegmentPlan {
    let v = p.speed_m_s;
    let (drag, gravity, rolling, per_wheel, motor_v) = motor_point(p, &st, v);
    let limit = p.arms.traction_limit_n(st.diameter_m);
    let motor_a = p
        .motor
        .current_for_torque_a(per_wheel * p.arms.wheel_radius_m);
    let (ib, vt) = battery_draw(p, motor_a, motor_v);
    let drive_s = if v > 0.0 { st.length_m / v } else { 0.0 };
    let (ib_dwell, vt_dwell) = battery_draw(p, 0.0, 0.0);
    let charge_ah = (ib * drive_s + ib_dwell * st.dwell_s) / 3600.0;
    let energy_wh = (ib * vt * drive_s + ib_dwell * vt_dwell * st.dwell_s) / 3600.0;
    let max_speed_m_s = max_speed(p, &st);
    let speed_reachable = per_wheel <= limit && motor_v + p.motor.bridge_drop_v <= vt;
    SegmentPlan {
        index,
        kind: kind.to_owned(),
        start_m,
        length_m: st.length_m,
        diameter_m: st.diameter_m,
        inclination_deg: st.inclination_deg,
        flow_m_s: st.flow_m_s,
        relative_speed_m_s: v - st.flow_m_s,
        drag_n: drag,
        gravity_n: gravity,
        rolling_n: rolling,
        force_per_wheel_n: per_wheel,
        traction_limit_n: limit,
        motor_current_a: motor_a,
        current_a: 3.0 * motor_a,
        motor_voltage_v: motor_v,
        battery_current_a: ib,
        battery_v: vt,
        power_w: ib * vt,
        drive_s,
        dwell_s: st.dwell_s,
        duration_s: drive_s + st.dwell_s,
        charge_ah,
        energy_wh,
        speed_reachable,
        max_speed_m_s,
        inspection_distance_m: if ib > 0.0 {
            v * p.capacity_ah() * 3600.0 / ib
        } else {
            f64::INFINITY
        },
    }
}

fn summarise(
    p: &PlanParams,
    route: &str,
    length_m: f64,
    segments: Vec<SegmentPlan>,
    end_dwell_s: f64,
) -> PlanReport {
    let capacity = p.capacity_ah();
    let usable = capacity * (1.0 - p.battery.reserve_fraction.clamp(0.0, 1.0));
    let max = |f: fn(&SegmentPlan) -> f64| segments.iter().map(f).fold(f64::NAN, f64::max);
    let (ib_dwell, vt_dwell) = battery_draw(p, 0.0, 0.0);
    let end_dwell_s = end_dwell_s.max(0.0);
    let charge: f64 =
        segments.iter().map(|s| s.charge_ah).sum::<f64>() + ib_dwell * end_dwell_s / 3600.0;
    let energy: f64 = segments.iter().map(|s| s.energy_wh).sum::<f64>()
        + ib_dwell * vt_dwell * end_dwell_s / 3600.0;
    let duration: f64 = segments.iter().map(|s| s.duration_s).sum::<f64>() + end_dwell_s;
    let drive_len: f64 = segments.iter().map(|s| s.length_m).sum();
    let mean_a = if duration > 0.0 {
        charge * 3600.0 / duration
    } else {
        0.0
    };
    let mut problems = Vec::new();
    for s in &segments {
        if s.force_per_wheel_n > s.traction_limit_n {
            problems.push(format!(
                "segment {} ({}): {:.1} N per wheel exceeds the traction limit {:.1} N",
                s.index, s.kind, s.force_per_wheel_n, s.traction_limit_n
            ));
        } else if !s.speed_reachable {
            problems.push(format!(
                "segment {} ({}): {:.2} m/s needs {:.2} V at the motor (+{:.1} V bridge), the \
                 battery gives {:.2} V; at most {:.2} m/s",
                s.index,
                s.kind,
                p.speed_m_s,
                s.motor_voltage_v,
                p.motor.bridge_drop_v,
                s.battery_v,
                s.max_speed_m_s
            ));
        }
    }
    if charge > usable {
        problems.push(format!(
            "needs {charge:.2} Ah, {usable:.2} Ah usable ({capacity:.2} Ah less the reserve)"
        ));
    }
    PlanReport {
        route: route.to_owned(),
        speed_m_s: p.speed_m_s,
        length_m,
        drag_n: max(|s| s.drag_n),
        force_per_wheel_n: max(|s| s.force_per_wheel_n),
        current_a: max(|s| s.current_a),
        battery_current_a: max(|s| s.battery_current_a),
        power_w: if duration > 0.0 {
            energy * 3600.0 / duration
        } else {
            0.0
        },
        peak_power_w: max(|s| s.power_w),
        duration_s: duration,
        charge_ah: charge,
        energy_wh: energy,
        capacity_ah: capacity,
        usable_ah: usable,
        electronics_w: p.electronics_load_w(),
        endurance_s: if mean_a > 0.0 {
            capacity * 3600.0 / mean_a
        } else {
            f64::INFINITY
        },
        inspection_distance_m: if charge > 0.0 {
            drive_len * capacity / charge
        } else {
            f64::INFINITY
        },
        margin_fraction: if usable > 0.0 {
            1.0 - charge / usable
        } else {
            -1.0
        },
        feasible: problems.is_empty(),
        problems,
        segments,
    }
}

/// Plans a mission along `route` at `params.speed_m_s`, with the overrides of `params`.
pub fn plan(route: &RouteMap, params: &PlanParams) -> PlanReport {
    let rows = route
        .segments()
        .iter()
        .enumerate()
        .map(|(i, seg): (usize, &Segment)| {
            let mid = 0.5 * (seg.start_m + seg.end_m);
            let st = Stretch {
                length_m: seg.length_m(),
                diameter_m: params.diameter_m.unwrap_or(seg.diameter_m),
                inclination_deg: route.inclination_at(mid).unwrap_or(0.0),
                flow_m_s: params
                    .flow_m_s
                    .unwrap_or_else(|| route.flow_at(mid).unwrap_or(0.0)),
                dwell_s: seg.action().map_or(0.0, |a| a.dwell_s),
            };
            plan_stretch(params, i, seg.kind_name(), seg.start_m, st)
        })
        .collect();
    // The final stop at B: electronics during its dwell.
    summarise(
        params,
        route.name(),
        route.total_length_m(),
        rows,
        route.end().action.dwell_s,
    )
}

/// Plans the paper's case: one straight, level pipe of `length_m` (or, with `None`, as far as
/// one charge goes), with `params`' flow (default none) and diameter (default 14 in).
pub fn plan_uniform(length_m: Option<f64>, params: &PlanParams) -> PlanReport {
    let mut st = Stretch {
        length_m: length_m.unwrap_or(1.0),
        diameter_m: params.diameter_m.unwrap_or(14.0 * INCH_M),
        inclination_deg: 0.0,
        flow_m_s: params.flow_m_s.unwrap_or(0.0),
        dwell_s: 0.0,
    };
    let probe = plan_stretch(params, 0, "straight", 0.0, st);
    if length_m.is_none() {
        st.length_m = probe.inspection_distance_m;
    }
    let row = plan_stretch(params, 0, "straight", 0.0, st);
    let mut report = summarise(params, "uniform", length_m.unwrap_or(0.0), vec![row], 0.0);
    if length_m.is_none() {
        // No route: a full charge, so no reserve is judged.
        report.margin_fraction = 0.0;
        report.problems.retain(|p| !p.starts_with("needs"));
        report.feasible = report.problems.is_empty();
    }
    report
}

/// A range or an endurance as printed: `unbounded` where the battery is not drawn from (one
/// charge divided by no current), else the number with the given decimals.
struct Unbounded(f64, usize);

impl std::fmt::Display for Unbounded {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0 == f64::INFINITY {
            f.pad("unbounded")
        } else {
            f.pad(&format!("{:.*}", self.1, self.0))
        }
    }
}

impl fmt::Display for PlanReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "plan: {} at {:.2} m/s, {:.1} m, battery {:.2} Ah ({:.2} usable), electronics {:.1} W",
            self.route,
            self.speed_m_s,
            self.length_m,
            self.capacity_ah,
            self.usable_ah,
            self.electronics_w
        )?;
        writeln!(
            f,
            "{:>3} {:<8} {:>7} {:>6} {:>6} {:>6} {:>6} {:>7} {:>7} {:>6} {:>6} {:>7} {:>8} {:>8}",
            "#",
            "kind",
            "len m",
            "D in",
            "incl°",
            "flow",
            "v_rel",
            "drag N",
            "F/whl N",
            "I A",
            "V mot",
            "P W",
            "time s",
            "range m"
        )?;
        for s in &self.segments {
            writeln!(
                f,
                "{:>3} {:<8} {:>7.2} {:>6.1} {:>6.1} {:>6.2} {:>6.2} {:>7.2} {:>7.2} {:>6.3} {:>6.2} {:>7.2} {:>8.1} {:>8}{}",
                s.index,
                s.kind,
                s.length_m,
                s.diameter_m / INCH_M,
                s.inclination_deg,
                s.flow_m_s,
                s.relative_speed_m_s,
                s.drag_n,
                s.force_per_wheel_n,
                s.current_a,
                s.motor_voltage_v,
                s.power_w,
                s.duration_s,
                Unbounded(s.inspection_distance_m, 0),
                if s.speed_reachable { "" } else { "  !" }
            )?;
        }
        writeln!(
            f,
            "total: drag ≤ {:.2} N, ≤ {:.2} N per wheel, motors ≤ {:.3} A (battery ≤ {:.3} A), \
             mean {:.2} W, {:.0} s, {:.3} Ah, {:.2} Wh",
            self.drag_n,
            self.force_per_wheel_n,
            self.current_a,
            self.battery_current_a,
            self.power_w,
            self.duration_s,
            self.charge_ah,
            self.energy_wh
        )?;
        writeln!(
            f,
            "one charge: {} h, {} m of inspection; margin {:.0} %: {}",
            Unbounded(self.endurance_s / 3600.0, 2),
            Unbounded(self.inspection_distance_m, 0),
            self.margin_fraction * 100.0,
            if self.feasible {
                "feasible"
            } else {
                "NOT feasible"
            }
        )?;
        for p in &self.problems {
            writeln!(f, "  - {p}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's worst case: 20-in pipe, 0.5 m/s against a 0.7 m/s flow, the battery of the
    /// configuration (12 V, 4.23 Ah: 3 h at 1.41 A).
    fn worst_case(electronics_w: Option<f64>) -> PlanParams {
        PlanParams {
            speed_m_s: 0.5,
            flow_m_s: Some(-0.7),
            diameter_m: Some(20.0 * INCH_M),
            electronics_w,
            ..PlanParams::default()
        }
    }

    #[test]
    fn reproduces_the_papers_worst_case() {
        let r = plan_uniform(None, &worst_case(Some(0.0)));
        assert!((r.drag_n - 25.9).abs() < 0.3, "{}", r.drag_n);
        assert!(
            (r.current_a - 1.41).abs() / 1.41 < 0.15,
            "{} A",
            r.current_a
        );
        assert!(
            (r.inspection_distance_m - 5400.0).abs() / 5400.0 < 0.10,
            "{} m",
            r.inspection_distance_m
        );
        assert!((r.endurance_s / 3600.0 - 3.0).abs() < 0.3);
        // The operating point: ~8.7 N and ~0.47 A per wheel.
        let s = &r.segments[0];
        assert!((s.force_per_wheel_n - 8.7).abs() / 8.7 < 0.15);
        assert!((s.motor_current_a - 0.47).abs() / 0.47 < 0.15);
        // The JSON carries the keys the CLI promises.
        let v: serde_json::Value = serde_json::from_str(&r.to_json()).unwrap();
        for k in [
            "drag_n",
            "force_per_wheel_n",
            "current_a",
            "power_w",
            "duration_s",
            "inspection_distance_m",
            "feasible",
        ] {
            assert!(v.get(k).is_some(), "{k}");
        }
        assert!(r.to_string().contains("one charge"));
    }

    #[test]
    fn electronics_load_lowers_the_range_by_what_it_draws() {
        let bare = plan_uniform(None, &worst_case(Some(0.0)));
        let p = worst_case(None);
        let pe = p.electronics_load_w();
        assert_eq!(pe, 4.0);
        let loaded = plan_uniform(None, &p);
        // Same motor current, the battery's current grows by about P_e / V_t, so the range
        // shrinks by the ratio of the battery currents.
        let ib0 = bare.battery_current_a;
        let vt = loaded.segments[0].battery_v;
        let expected = bare.inspection_distance_m * ib0 / (ib0 + pe / vt);
        assert!(
            (loaded.inspection_distance_m - expected).abs() / expected < 0.01,
            "{} vs {}",
            loaded.inspection_distance_m,
            expected
        );
        // About 4 W / 12 V = 0.33 A on ~1.45 A: ~19 % less.
        let drop = 1.0 - loaded.inspection_distance_m / bare.inspection_distance_m;
        assert!((0.15..0.22).contains(&drop), "{drop}");
    }

    #[test]
    fn uphill_needs_more_current_and_routes_sum_up() {
        let map = RouteMap::from_toml_str(
            r#"
            name = "hill"
            diameter_in = 14
            [[segment]]
            kind = "straight"
            length_m = 10.0
            [[segment]]
            kind = "bend"
            angle_deg = 90
            radius_d = 1.5
            turn = "up"
            dwell_s = 30
            [[segment]]
            kind = "straight"
            length_m = 10.0
            inclination_deg = 10.0
            "#,
            "hill.toml",
        )
        .unwrap();
        let p = PlanParams {
            speed_m_s: 0.2,
            ..PlanParams::default()
        };
        let r = plan(&map, &p);
        assert_eq!(r.segments.len(), 3);
        let (flat, hill) = (&r.segments[0], &r.segments[2]);
        // Gravity adds m g sin α R / (η n k_t) to the three motors' current (~0.2 A here).
        let extra = 2.23 * STANDARD_GRAVITY * 10f64.to_radians().sin() * 0.05
            / p.motor.wheel_torque_per_a();
        assert!(
            (hill.current_a - flat.current_a - extra).abs() < 1e-9 && extra > 0.15,
            "{} vs {}",
            hill.current_a,
            flat.current_a
        );
        assert!((hill.gravity_n - 2.23 * STANDARD_GRAVITY * 10f64.to_radians().sin()).abs() < 1e-9);
        let drive: f64 = r.segments.iter().map(|s| s.drive_s).sum();
        assert!((r.duration_s - drive - 30.0).abs() < 1e-9);
        assert!(r.feasible, "{r}");
        // Against a 1 m/s flow at the same speed: more drag, more current.
        let against = plan(
            &map,
            &PlanParams {
                flow_m_s: Some(-1.0),
                ..p.clone()
            },
        );
        assert!(against.segments[0].current_a > flat.current_a);
        // A tiny battery makes it infeasible.
        let tiny = plan(
            &map,
            &PlanParams {
                battery_ah: Some(0.001),
                ..p
            },
        );
        assert!(!tiny.feasible);
    }
}
