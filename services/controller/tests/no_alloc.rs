//! `Controller::step` does not touch the heap (a counting global allocator proves it): 2000
//! steps through every phase — idle, stabilise, track, steer through a whole bend to the
//! error check's completion — with missed deadlines, invalid inputs and diameter changes from
//! the navigator's command, in both mixing modes. Construction may allocate (it solves the
//! gain schedule); only the step loop is counted.
#![allow(missing_docs, unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::f64::consts::FRAC_PI_2;
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{UnitQuaternion, Vector3};
use pipebot_config::Config;
use pipebot_controller::{ControlInputs, ControlOutput, Controller, ControllerParams, MixMode};
use pipebot_msgs::{NavCommand, Phase, PhaseCode};

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// Only the measuring thread's allocations count (the test harness has threads of its own).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to the system allocator, only counting.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(Cell::get).unwrap_or(false) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const STEPS: usize = 2000;
const DT_NS: u64 = 5_000_000;
const DT_S: f64 = 0.005;
const WHEEL_RADIUS_M: f64 = 0.05;
const SPEED_M_S: f64 = 0.2;
const BEND_RADIUS_M: f64 = 0.5;
const TURN_START_M: f64 = 0.05;
const STEER_FROM: usize = 700;

/// What step `k` does: `Controller::step` on this command and these inputs, or (`missed`)
/// `Controller::deadline_missed` at the inputs' stamp.
#[derive(Clone, Copy)]
struct Action {
    nav: NavCommand,
    inputs: ControlInputs,
    missed: bool,
}

fn nav(phase: Phase, speed_m_s: f64, diameter_m: f64) -> NavCommand {
    NavCommand {
        phase: PhaseCode::from(phase),
        speed_m_s,
        hold_arc_length_m: f64::NAN,
        diameter_m,
        config_index: u32::MAX,
        ..NavCommand::default()
    }
}

/// The 2000-step scenario, built before counting.
fn scenario() -> Vec<Action> {
    let tilt = UnitQuaternion::from_euler_angles(0.0, 1f64.to_radians(), 0.5f64.to_radians());
    let bend_len = FRAC_PI_2 * BEND_RADIUS_M;
    let mut x = 0.0f64;
    let mut x_entry = None;
    let mut actions = Vec::with_capacity(STEPS);
    for k in 0..STEPS {
        let stamp_ns = 1_000_000_000 + k as u64 * DT_NS;
        let missed = (1800..1810).contains(&k);
        let (cmd, moving) = match k {
            0..100 => (nav(Phase::Idle, 0.0, 0.0), false),
            100..250 => (nav(Phase::Stabilise, 0.0, 0.3556), false),
            250..400 => (nav(Phase::Stabilise, 0.0, 0.3048), false),
            400..550 => (nav(Phase::Track, SPEED_M_S, 0.3048), true),
            550..STEER_FROM => (nav(Phase::Track, SPEED_M_S, 0.4064), true),
            STEER_FROM..1700 => {
                let d = if k < 1600 { 0.4064 } else { 0.3556 };
                (
                    NavCommand {
                        turn_angle_rad: FRAC_PI_2,
                        turn_plane_rad: 0.0,
                        bend_radius_m: BEND_RADIUS_M,
                        turn_start_m: TURN_START_M,
                        config_index: 1,
                        ..nav(Phase::Steer, SPEED_M_S, d)
                    },
                    true,
                )
            }
            1700..1800 => (nav(Phase::Track, SPEED_M_S, 0.3556), true),
            // No inputs by the deadline (1800..1810), then invalid attitudes (1810..1830).
            1800..1830 => (nav(Phase::Track, SPEED_M_S, 0.3556), true),
            1830..1900 => (nav(Phase::Stabilise, 0.0, 0.0), false),
            _ => (nav(Phase::Stabilise, 0.0, f64::NAN), false),
        };
        if k >= STEER_FROM && x_entry.is_none() {
            x_entry = Some(x);
        }
        // The robot turns with the bend: about +z (a left turn, plane 0) by its progress.
        let turned = x_entry.map_or(0.0, |e| {
            ((x - e - TURN_START_M) / BEND_RADIUS_M).clamp(0.0, bend_len / BEND_RADIUS_M)
        });
        let w = if moving {
            SPEED_M_S / WHEEL_RADIUS_M
        } else {
            0.0
        };
        let a = x / WHEEL_RADIUS_M;
        let wobble = 0.01 * (k as f64 * 0.07).sin();
        let inputs = ControlInputs {
            stamp_ns,
            attitude: UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turned) * tilt,
            attitude_valid: !(1810..1830).contains(&k),
            body_rate_rad_s: Vector3::new(0.0, wobble, -wobble),
            wheel_speed_rad_s: [w + wobble, w - wobble, w],
            wheel_angle_rad: [a, a + 0.001, a - 0.001],
            battery_v: 11.1,
        };
        actions.push(Action {
            nav: cmd,
            inputs,
            missed,
        });
        if moving {
            x += SPEED_M_S * DT_S;
        }
    }
    actions
}

/// What the loop saw, in fixed-size fields (recording must not allocate either).
#[derive(Default)]
struct Seen {
    phases: [bool; 4],
    turn_complete: bool,
    frame_turns: u32,
    diameters: [f32; 4],
    n_diameters: usize,
    last: Option<ControlOutput>,
}

impl Seen {
    fn record(&mut self, out: &ControlOutput, ctl: &Controller) {
        self.phases[ctl.phase() as usize] = true;
        self.turn_complete |= out.status.turn_status == pipebot_msgs::TurnStatus::Complete.code();
        self.frame_turns += u32::from(out.frame_turn.is_some());
        let d = out.status.diameter_m;
        if d != 0.0
            && !self.diameters[..self.n_diameters].contains(&d)
            && self.n_diameters < self.diameters.len()
        {
            self.diameters[self.n_diameters] = d;
            self.n_diameters += 1;
        }
        self.last = Some(*out);
    }
}

#[test]
fn step_does_not_allocate_in_any_phase() {
    let actions = scenario();
    assert_eq!(actions.len(), STEPS);
    for mix in [MixMode::CommonDifferential, MixMode::PerWheel] {
        let params = ControllerParams {
            mix,
            ..ControllerParams::from_config(&Config::default(), 0.3556)
        };
        assert_eq!(params.wheel_radius_m, WHEEL_RADIUS_M);
        let mut ctl =
            Controller::new(params, &pipebot_config::RobotConfig::default()).expect("gains");
        let mut seen = Seen::default();

        COUNTING.with(|c| c.set(true));
        let before = ALLOCS.load(Ordering::Relaxed);
        for a in &actions {
            let out = if a.missed {
                ctl.deadline_missed(a.inputs.stamp_ns)
            } else {
                ctl.step(&a.nav, &a.inputs)
            };
            seen.record(&out, &ctl);
        }
        let after = ALLOCS.load(Ordering::Relaxed);
        COUNTING.with(|c| c.set(false));

        assert_eq!(after - before, 0, "{mix:?}: step allocated");
        for p in [Phase::Idle, Phase::Stabilise, Phase::Track, Phase::Steer] {
            assert!(seen.phases[p as usize], "{mix:?}: never in {p:?}");
        }
        assert!(seen.turn_complete, "{mix:?}: the turn never completed");
        assert_eq!(seen.frame_turns, 1, "{mix:?}: one completed turn");
        let mut d = seen.diameters[..seen.n_diameters].to_vec();
        d.sort_by(f32::total_cmp);
        assert_eq!(
            d,
            [0.3048f32, 0.3556, 0.4064],
            "{mix:?}: gains for each diameter"
        );
        let last = seen.last.unwrap().status;
        assert_eq!(last.deadline_misses, 10, "{mix:?}");
        assert_eq!(
            last.invalid_inputs, 20,
            "{mix:?}: 20 invalid attitudes (missed deadlines count apart)"
        );
        assert_eq!(last.steps as usize, STEPS, "{mix:?}");
        // The controller's pipe frame is the one after the left turn.
        let expected = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2);
        assert!(
            ctl.pipe_frame().angle_to(&expected) < 1e-9,
            "{mix:?}: frame {:?}",
            ctl.pipe_frame()
        );
    }
}
