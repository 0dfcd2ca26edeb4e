//! Navigator of pipebot: the mission from insertion point A to extraction point B (paper
//! section 5 and fig. 15; docs/architecture.md, Localisation and navigation).
//!
//! A sans-IO state machine: [`Navigator::step`] takes the localizer's
//! [`PoseEstimate`](pipebot_msgs::PoseEstimate) and the controller's
//! [`ControllerStatus`](pipebot_msgs::ControllerStatus) at the pose rate and returns the
//! [`NavCommand`](pipebot_msgs::NavCommand) for the controller, the
//! [`MissionStatus`](pipebot_msgs::MissionStatus) and, at a dwell's start and end, a
//! [`MeasureEvent`](pipebot_msgs::MeasureEvent). The daemon wires it to the bus; nothing here
//! does I/O, and `step` does not allocate (detail texts are formatted into fixed buffers).
//!
//! ```text
//!  Idle ──start(route)──▶ Starting ──pose Tracking and converged──▶ Travelling(CT1)
//!  phase 0                phase 1; pose Converging: phase 2 towards  phase 2
//!                         CT1's mark, phase 1 once there (30 s: Failed)
//!
//!  Travelling(k)  phase 2 at speed_m_s; within approach_distance + v²/(2a) of stop k's mark:
//!       │         approach_speed_m_s (latched)
//!       │ estimate ≥ mark − latency_s·v (with std < stop_std_m), or ≥ mark (any std)
//!       ▼
//!  Dwelling(k)    phase 1; once still: stop recorded, MeasureEvent started=1;
//!       │         after the dwell (capped by max_dwell_s): MeasureEvent started=0
//!       │         (waiting for the measurement: at least dwell_s, then until the
//!       │         measurement service reports it Done or Aborted, at most the cap)
//!       ├────────────────────────────── k = B ──────────────────────────▶ Completed (phase 1)
//!       ▼
//!  Steering(k)    bend or tee into a branch: phase 3 (angle, plane, radius, turn_start_m);
//!       │         tee straight on: phase 2 at steer_speed_m_s
//!       │ estimate ≥ end of k (and, turning, turn_status 3 for k)
//!       ├────────────────────────────── turn_status 5 for k ────────────▶ Failed (phase 1)
//!       ▼
//!  Travelling(k+1) …
//!
//!  Travelling(k)/Stopping(k) ──the pipe turns the body ≥ 0.2 rad about k's turn axis, the
//!       estimate's 3σ reaching k──▶ Steering(k) from where the robot is, no stop at k
//!
//!  any active state ──pause──▶ Paused (phase 1) ──resume──▶ the same state (a dwell resumes)
//!  any active state ──abort──▶ Aborted (phase 1)
//!  Travelling/Steering ──pose Lost──▶ Paused "localizer lost" (phase 1) ──Tracking──▶ the same
//!       (Tracking elsewhere than the last fix + odometry: Failed, naming both)
//!  any but Starting ──lost for more than 30 s──▶ Failed (phase 1), naming the last fix
//!  Completed, Failed, Aborted: phase 1 for good (never phase 0: the watchdog decides on the
//!  motors); a new start() begins the next mission.
//! ```
//!
//! A pause (or a lost pose) that arrives while the controller is inside a turn (turn status 2
//! or 4 for the configuration being steered) takes effect when the turn completes: the
//! controller cannot resume a turn it was interrupted in (its reference frame is rotated only
//! when a turn completes), so stopping in the middle of a bend would leave the stabiliser
//! fighting the pipe. An abort is always immediate.
//!
//! # Decisions where the route format and the messages are silent
//! * **Tee into a branch** (`branch-*`, and `run-*` from the branch): a 90° turn towards the
//!   exit's side (plane = the side's roll: left 0, up π/2, right π, down −π/2) whose arc is the
//!   route crate's path length π (D_run + D_branch)/8, i.e. radius = length/(π/2) = (D_run +
//!   D_branch)/4, the constant curvature the plant uses. A tee straight on: no turn, phase 2 at
//!   `steer_speed_m_s` from the mark to the tee's end.
//! * **A fitting met before its stop**: a blind fitting at the end of a long straight whose
//!   map length is off by more than the stop distance turns the robot before the estimate
//!   reaches the mark. The body's turn about the fitting's own axis, in its sense (the
//!   controller's pitch and yaw errors while it holds the straight), is the sign: the
//!   navigator steers the fitting from there and skips its stop and measurement
//!   ([`Navigator::entered_unseen`] counts them, the detail names them) rather than hold the
//!   body against the bend's wall.
//! * **Stop gate**: with `std_m ≥ stop_std_m` the robot creeps at the approach speed and stops
//!   at the mark itself (no latency advance) rather than driving on into the configuration.
//! * **Dwell start**: phase 1 is commanded at the trigger; the dwell, its `MeasureEvent` and the
//!   stop record begin once the estimate and the odometry both read below 0.01 m/s (or 2 s
//!   after the command). A pause freezes a dwell; a lost localizer does not (the robot is
//!   still), but its 30 s limit runs.
//! * **Waiting for the measurement** ([`NavigatorOptions::wait_for_measurement`], set from
//!   `probes.enabled`): a dwell at a stop whose map names a measurement lasts at least its
//!   `dwell_s` and until a `MeasurementStatus` for this dwell (its `started_ns` the dwell's
//!   `MeasureEvent` stamp, its configuration index the stop's) reads Done or Aborted, at most
//!   `max_dwell_s` (or `measurement_wait_max_s` when the mission sets no cap); the status
//!   detail reads "measuring at CT2: 3/6 settled". A status of another stop or an older dwell
//!   is ignored. Off, the dwell is the map's `dwell_s`.
//! * **Turn start**: `turn_start_m` = start − estimate when phase 3 is commanded, frozen for
//!   the engagement and measured again after a hold (the controller restarts an unfinished
//!   turn from where it is when phase 3 is commanded again).
//! * **Global start** (the localizer `Converging`: the position unknown along the first
//!   segment): a robot standing still sees nothing new, so it drives towards the first stop
//!   in phase 2 — the mission speed while the estimate's mean + 3σ is short of the approach
//!   zone, the approach speed from there — and holds in phase 1 at the mark until the filter
//!   converges; no stop is made and no measurement started on an unconverged estimate. Held
//!   there for 30 s, the mission fails naming the position and σ.
//! * **Recovery after a loss** is accepted where the last fix carried on by the odometry
//!   says the robot is (3σ of each, 5 % of the odometry, 5 cm): a loss from a few misleading
//!   echoes ends where it began. Anywhere else the mission fails naming the last fix and the
//!   new one: the robot holds while lost, and a fix from a stationary view is a guess between
//!   look-alike features (2 of 3 were metres off after kidnaps on the default network); and if
//!   it is right, the robot was carried past (or back over) stops and turns the mission's
//!   record does not know about. Either way an operator decides.
//! * **No mission**: phase 0 (Idle) before the first mission only; a refused start leaves the
//!   state as it was and puts the reason in the status's detail.
//! * **ETA**: straights at the mission speed, each configuration from its mark to its end at
//!   the steering speed, plus the dwells left (the slower approach is not counted). Progress:
//!   estimate / B's stop mark.

pub mod loader;
mod navigator;
mod plan;
mod request;
pub mod service;
mod text;

pub use loader::RouteLoader;
pub use navigator::{
    LOST_TIMEOUT_S, MeasurementWaits, NavOutput, Navigator, NavigatorOptions, SAFETY_STALE_NS,
    StopRecord,
};
pub use plan::{check_route, check_segments, min_bend_radius_m};
pub use request::{CheckedRequest, MAX_REQUEST_SPEED_M_S, RequestError, check_request};
pub use service::{NavigatorService, RequestCounts, ServiceError, StartCounts};

use pipebot_msgs::MissionState;

/// Why a mission request was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MissionError {
    /// A segment's pipe is narrower or wider than the robot's arms adapt to.
    #[error(
        "route does not fit the robot: segment {segment}: pipe diameter {diameter_m:.4} m ({d_in:.1} in) outside the robot's {min_m:.4}–{max_m:.4} m",
        d_in = plan::inches(*.diameter_m)
    )]
    DiameterOutOfRange {
        /// 0-based segment index (the map's `segment[i]`).
        segment: usize,
        /// The segment's diameter, m.
        diameter_m: f64,
        /// The robot's smallest pipe, m.
        min_m: f64,
        /// The robot's largest pipe, m.
        max_m: f64,
    },
    /// A tee's branch the robot travels through is outside the robot's range.
    #[error(
        "route does not fit the robot: segment {segment}: tee branch diameter {diameter_m:.4} m ({d_in:.1} in) outside the robot's {min_m:.4}–{max_m:.4} m",
        d_in = plan::inches(*.diameter_m)
    )]
    BranchDiameterOutOfRange {
        /// 0-based segment index.
        segment: usize,
        /// The branch's diameter, m.
        diameter_m: f64,
        /// The robot's smallest pipe, m.
        min_m: f64,
        /// The robot's largest pipe, m.
        max_m: f64,
    },
    /// A bend tighter than the robot passes.
    #[error(
        "route does not fit the robot: segment {segment}: bend radius {radius_m:.4} m below the {min_radius_m:.4} m the robot passes in a {diameter_m:.4} m pipe"
    )]
    BendTooTight {
        /// 0-based segment index.
        segment: usize,
        /// The bend's centreline radius, m.
        radius_m: f64,
        /// The smallest radius the robot passes there, m ([`min_bend_radius_m`]).
        min_radius_m: f64,
        /// The pipe's diameter, m.
        diameter_m: f64,
    },
    /// A mission speed that is not finite, negative or above [`MAX_REQUEST_SPEED_M_S`].
    #[error(
        "mission speed {speed_m_s} m/s out of range, expected 0 (the configured speed) or 0 < speed <= {max}",
        max = MAX_REQUEST_SPEED_M_S
    )]
    SpeedOutOfRange {
        /// The speed asked for, m/s.
        speed_m_s: f64,
    },
    /// A mission is under way; abort it first.
    #[error("a mission is already {}: abort it first", .state.name())]
    Busy {
        /// Its state.
        state: MissionState,
    },
    /// There is no mission to act on.
    #[error("no mission")]
    NoMission,
    /// The mission has ended.
    #[error("the mission has ended ({})", .state.name())]
    Ended {
        /// How it ended.
        state: MissionState,
    },
    /// Pause while paused.
    #[error("the mission is already paused")]
    AlreadyPaused,
    /// Resume while not paused.
    #[error("the mission is not paused")]
    NotPaused,
}
