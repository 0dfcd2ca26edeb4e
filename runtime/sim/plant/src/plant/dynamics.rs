//! The robot's dynamics per integration substep (appendix A.3–A.5, see the parent module's
//! equations): the motors on the delayed drive, each arm's wall contact and wheel traction,
//! the longitudinal motion against drag, gravity and obstacles, the body's rotations, and the
//! battery. The steps run in this order every substep; each reads what the one before it left.

use std::f64::consts::FRAC_PI_2;

use pipebot_plant_api::STANDARD_GRAVITY;
use pipebot_route::SegmentKind;
use pipebot_wire::MotorMode;

use super::{Local, PhysicalPlant, WHEEL_ANGLES_RAD};

/// What the wheels' contacts put on the body in one substep, summed over the three wheels.
#[derive(Debug, Clone, Copy, Default)]
struct ContactLoads {
    /// Traction along the pipe axis, N.
    fx: f64,
    /// Moment about y (A.4), N·m.
    my: f64,
    /// Moment about z (A.5), N·m.
    mz: f64,
    /// Rolling resistance, N.
    roll_res: f64,
    /// Sum of the normal forces, N (the obstacles' resistance scales with it).
    n_sum: f64,
}

impl PhysicalPlant {
    /// One integration substep of `h` (s) against `block`, the nearest face the robot cannot
    /// pass (true arc length, m). The tilt is taken once, at the substep's start: the contacts
    /// and the longitudinal balance both project through it before the rotations move it.
    pub(super) fn substep(&mut self, h: f64, block: Option<f64>) {
        let tilt = self.st.phi_rad.cos() * self.st.psi_rad.cos();
        self.drive_motors(h);
        let loads = self.wheel_contacts(h, tilt);
        self.longitudinal(h, block, tilt, &loads);
        self.rotations(h, &loads);
        self.battery(h);
        self.st.time_s += h;
    }

    /// The motors (with the delayed drive) on the wheel speeds the last substep left.
    fn drive_motors(&mut self, h: f64) {
        for (k, m) in self.motors.iter_mut().enumerate() {
            let d = &self.active[k];
            m.step(h, d.mode, d.duty, d.voltage_v, self.st.wheel_speed_rad_s[k]);
        }
    }

    /// Each arm follows the wall; each wheel sticks (elastic deflection and slip damping,
    /// implicit in the wheel speed because the contact is stiff) or slides at μN, with μ the
    /// slick patch's where the robot is on one. Returns the loads the wheels put on the body.
    fn wheel_contacts(&mut self, h: f64, tilt: f64) -> ContactLoads {
        let p = &self.params;
        let l = self.local;
        let st = &mut self.st;
        let half_d = l.diameter_m / 2.0;
        let r_w = p.arms.wheel_radius_m;
        let j = p.wheel_inertia_kg_m2 + p.motor.reflected_inertia_kg_m2();
        let cs = p.slip_coefficient_n_s_per_m;
        let kc = p.contact_stiffness_n_per_m.max(0.0);

        let mut fx = 0.0;
        let mut my = 0.0;
        let mut mz = 0.0;
        let mut roll_res = 0.0;
        let mut n_sum = 0.0;
        let mu = p
            .slick_patches
            .iter()
            .find(|&&(from, to, _)| (from..to).contains(&st.s_m))
            .map_or(p.arms.friction_coefficient, |&(_, _, mu)| mu);
        for (k, beta0) in WHEEL_ANGLES_RAD.iter().enumerate() {
            // Arm: follows the wall with its spring and damping.
            let wn = p.arms.natural_frequency_rad_s;
            let zeta = p.arms.damping_ratio;
            let rho = st.arm_radius_m[k];
            self.arm_rate[k] += h * (wn * wn * (half_d - rho) - 2.0 * zeta * wn * self.arm_rate[k]);
            let mut rho = rho + h * self.arm_rate[k];
            if rho >= half_d {
                rho = half_d;
                self.arm_rate[k] = self.arm_rate[k].min(0.0);
            }
            st.arm_radius_m[k] = rho;
            let contact = (1.0 - (half_d - rho) / 1e-3).clamp(0.0, 1.0);
            let n = p.arms.normal_force_at_radius_n(half_d) * contact;
            n_sum += n;

            let beta = beta0 + st.roll_rad;
            let (ry, rz) = (half_d * beta.cos(), half_d * beta.sin());
            let toward = ry * l.normal[1] + rz * l.normal[2];
            let u = st.v_m_s * tilt * (1.0 - l.curvature * toward) + st.phi_rate_rad_s * rz
                - st.psi_rate_rad_s * ry;
            let tau = self.motors[k].wheel_torque_nm();
            let w = st.wheel_speed_rad_s[k];
            let b = p.wheel_friction_nm_s;
            // Stick: F = k δ + c (R ω − u), δ̇ = R ω − u; implicit in ω (stiff).
            let delta = self.deflection_m[k];
            let c_eff = cs + kc * h;
            let mut w_new = (j * w + h * (tau - r_w * kc * delta + r_w * c_eff * u))
                / (j + h * (r_w * r_w * c_eff + b));
            let mut f = kc * delta + c_eff * (r_w * w_new - u);
            let limit = mu * n;
            st.slipping[k] = f.abs() > limit;
            if st.slipping[k] {
                // Slide: kinetic friction at the limit, the deflection at its elastic limit.
                f = limit * f.signum();
                w_new = (j * w + h * (tau - r_w * f)) / (j + h * b);
                self.deflection_m[k] = if kc > 0.0 { f / kc } else { 0.0 };
            } else {
                self.deflection_m[k] = delta + h * (r_w * w_new - u);
            }
            st.wheel_angle_rad[k] += 0.5 * (w + w_new) * h;
            st.wheel_speed_rad_s[k] = w_new;
            st.traction_n[k] = f;
            fx += f;
            my += rz * f;
            mz -= ry * f;
            roll_res += p.arms.rolling_coefficient * n * (u / 0.01).tanh();
        }

        ContactLoads {
            fx,
            my,
            mz,
            roll_res,
            n_sum,
        }
    }

    /// A.3 along the pipe: traction against gravity, drag, rolling resistance and the
    /// obstacles, the speed and arc length stopped at a blocking face.
    fn longitudinal(&mut self, h: f64, block: Option<f64>, tilt: f64, loads: &ContactLoads) {
        let (block, resist) = self.obstacle_resistance(h, block, loads.n_sum);
        let p = &self.params;
        let l = self.local;
        let st = &mut self.st;
        let ContactLoads { fx, roll_res, .. } = *loads;

        // A.3: longitudinal.
        let drag = p.drag.force_n(st.v_m_s - l.flow_m_s);
        let gravity = p.mass_kg * STANDARD_GRAVITY * l.sin_alpha;
        let net = tilt * fx - gravity + drag - roll_res;
        let mut v;
        if resist > 0.0 && st.v_m_s >= 0.0 && (st.v_m_s > 0.0 || net > 0.0) {
            if st.v_m_s <= 1e-12 && net <= resist {
                v = 0.0;
            } else {
                v = st.v_m_s + h * (net - resist) / p.mass_kg;
                if v < 0.0 && net <= resist {
                    v = 0.0;
                }
            }
        } else {
            v = st.v_m_s + h * net / p.mass_kg;
        }
        let mut s = st.s_m + h * v;
        if let Some(bk) = block
            && s >= bk
        {
            s = bk;
            v = v.min(0.0);
        }
        s = s.max(0.0);
        st.a_m_s2 = (v - st.v_m_s) / h;
        st.v_m_s = v;
        st.s_m = s;
    }

    /// The obstacles at the robot: `block` lowered to the face of an impassable one ahead, and
    /// the resistance (N) of a step whose edge the wheels ride up or reach this substep.
    fn obstacle_resistance(&self, h: f64, block: Option<f64>, n_sum: f64) -> (Option<f64>, f64) {
        let p = &self.params;
        let st = &self.st;
        let r_w = p.arms.wheel_radius_m;
        let mut block = block;
        // A step whose edge the wheels are riding up: static-friction-like resistance
        // Σ N tan θ (the module docs of `network`); impassable ones block.
        let mut resist = 0.0_f64;
        for o in &p.obstacles {
            let slope = o.edge_slope(r_w);
            if slope.is_infinite() {
                if o.at_m >= st.s_m - 1e-9 {
                    block = Some(block.map_or(o.at_m, |b: f64| b.min(o.at_m)));
                }
            } else if slope > 0.0
                && st.s_m >= o.at_m - 1e-9
                && st.s_m < o.at_m + o.climb_length_m(r_w)
            {
                resist = resist.max(n_sum * slope);
            } else if slope > 0.0 && st.s_m < o.at_m && st.s_m + h * st.v_m_s.max(0.0) >= o.at_m {
                // Arriving at the face this substep.
                resist = resist.max(n_sum * slope);
            }
        }
        (block, resist)
    }

    /// A.4, A.5 and the roll: the body's rotations under the wheels' moments.
    fn rotations(&mut self, h: f64, loads: &ContactLoads) {
        let p = &self.params;
        let l = self.local;
        let st = &mut self.st;
        let ContactLoads { my, mz, .. } = *loads;
        // A.4, A.5: rotations, not linearised; bounded by the pipe.
        let kt = p.tilt_stiffness_nm_per_rad;
        let ct = p.tilt_damping_nm_s_per_rad;
        let phi_acc = (st.phi_rad.cos() * my - kt * st.phi_rad - ct * st.phi_rate_rad_s) / self.iyy;
        let psi_acc = (st.psi_rad.cos() * mz - kt * st.psi_rad - ct * st.psi_rate_rad_s) / self.izz;
        st.phi_rate_rad_s += h * phi_acc;
        st.psi_rate_rad_s += h * psi_acc;
        st.phi_rad += h * st.phi_rate_rad_s;
        st.psi_rad += h * st.psi_rate_rad_s;
        let max = p.max_tilt_rad;
        for (ang, rate) in [
            (&mut st.phi_rad, &mut st.phi_rate_rad_s),
            (&mut st.psi_rad, &mut st.psi_rate_rad_s),
        ] {
            if ang.abs() > max {
                *ang = ang.clamp(-max, max);
                *rate = 0.0;
            }
        }
        // Roll: passive, weakly damped pendulum.
        let roll_acc =
            (-p.mass_kg * STANDARD_GRAVITY * l.cos_alpha * p.roll_offset_m * st.roll_rad.sin()
                - p.roll_damping_nm_s_per_rad * st.roll_rate_rad_s)
                / self.ixx;
        st.roll_rate_rad_s += h * roll_acc;
        st.roll_rad += h * st.roll_rate_rad_s;
    }

    /// The battery: the motors' draw through the bridges' duty plus the electronics, the
    /// charge it takes and the terminal voltage it leaves.
    fn battery(&mut self, h: f64) {
        let p = &self.params;
        let st = &mut self.st;
        // Battery: motors through the bridges' duty, plus the electronics.
        let vt_prev = st.battery_v.max(1.0);
        let mut load = p.battery.electronics_w.max(0.0) / vt_prev;
        for (k, m) in self.motors.iter().enumerate() {
            if self.active[k].mode == MotorMode::Drive {
                load += (self.active[k].duty.abs() * m.current_a() * self.active[k].duty.signum())
                    .max(0.0);
            }
        }
        st.battery_current_a = load;
        let cap_as = p.battery.capacity_ah.max(1e-6) * 3600.0;
        st.soc = (st.soc - load * h / cap_as).clamp(0.0, 1.0);
        st.battery_v =
            p.battery.nominal_v * (0.95 + 0.10 * st.soc) - p.battery.internal_resistance_ohm * load;
    }

    pub(super) fn nearest_block(&self) -> Option<f64> {
        let s = self.st.s_m;
        let cap = self
            .true_route
            .end_cap_at_m()
            .or(Some(open_end_block_m(self.true_route.total_length_m())));
        self.params
            .blocks_at_m
            .iter()
            .copied()
            .chain(cap)
            .filter(|&b| b >= s - 1e-9)
            .min_by(f64::total_cmp)
    }

    pub(super) fn update_local(&mut self) {
        let route = &self.true_route;
        let s = self.st.s_m.clamp(0.0, route.total_length_m());
        let d = route.diameter_at(s).unwrap_or(self.local.diameter_m);
        let alpha = route.inclination_at(s).unwrap_or(0.0).to_radians();
        let flow = route.flow_at(s).unwrap_or(0.0);
        let (mut curvature, mut normal) = (0.0, [0.0, 1.0, 0.0]);
        if let Some(seg) = route.segment_at(s) {
            match &seg.kind {
                SegmentKind::Bend(b) => {
                    curvature = 1.0 / b.radius_m.max(1e-3);
                    normal = b.turn.direction();
                }
                SegmentKind::Tee(t) => {
                    if let Some(side) = t.exit.turn() {
                        curvature = FRAC_PI_2 / seg.length_m().max(1e-3);
                        let r = side.roll_deg().to_radians();
                        normal = [0.0, r.cos(), r.sin()];
                    }
                }
                SegmentKind::Straight(_) => {}
            }
        }
        // A left or right turn (the bend plane horizontal) is a plan bend: the pipe frame
        // turns about the vertical, `(sin α, 0, cos α)` in a pipe inclined by α, and pitches
        // only as the inclination, interpolated through the fitting, says. About the pipe's
        // own z (as a turn up or down is about its y) a sloped pipe's frame would end level
        // while gravity kept it inclined: the attitude filter integrated one and was corrected
        // towards the other, and every 90° turn on a 15° slope left the body yawed 2.6° in its
        // pipe (world 636: 27° after 22 turns, the wheels under-reading, the localizer lost).
        let turn_per_m = if curvature > 0.0 && normal[2].abs() < 1e-9 {
            let h = 1e-4;
            let slope_per_m = (route.inclination_at(s + h).unwrap_or(0.0)
                - route.inclination_at(s - h).unwrap_or(0.0))
            .to_radians()
                / (2.0 * h);
            let k = curvature * normal[1];
            [k * alpha.sin(), -slope_per_m, k * alpha.cos()]
        } else {
            [0.0, -normal[2], normal[1]].map(|a| a * curvature)
        };
        self.local = Local {
            diameter_m: d,
            sin_alpha: alpha.sin(),
            cos_alpha: alpha.cos(),
            flow_m_s: flow,
            curvature,
            normal,
            turn_per_m,
        };
    }

    pub(super) fn specific_force_pipe(&self) -> [f64; 3] {
        let l = &self.local;
        let v = self.st.v_m_s;
        let ac = l.curvature * v * v;
        [
            self.st.a_m_s2 + STANDARD_GRAVITY * l.sin_alpha,
            ac * l.normal[1],
            ac * l.normal[2] + STANDARD_GRAVITY * l.cos_alpha,
        ]
    }
}

/// Where a route without an end cap stops the body, m from A on the true network of
/// `total_m`: the main goes on beyond B, unmapped, further than any map error can put B (the
/// map's straights are off by at most 9 %, so 10 % of the route and a metre more), and a
/// robot that overruns that far is lost anyway. It was 0.5 m past the true end, which a
/// map 9 % long on its last straight put before B: generated world 185 (a 27 m last straight)
/// stalled 0.2 m short of its own end with the estimate still 0.2 m short of B.
pub(super) fn open_end_block_m(total_m: f64) -> f64 {
    total_m * 1.1 + 1.0
}
