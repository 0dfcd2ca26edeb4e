//! Motion controller of pipebot (paper section 4 and appendix B; docs/architecture.md, Control).
//!
//! * [`lqr`]: the phase-1 stabiliser design — appendix B's model from the configuration and the
//!   pipe diameter, continuous and discrete Riccati solvers, `pipebot tune lqr`'s report.
//! * [`schedule`]: the discrete gains solved on a diameter grid at start-up, interpolated in
//!   the loop (no solving, no allocation at run time).
//! * [`pid`]: the common mode's PID (derivative on the measurement, anti-windup).
//! * [`motor`]: wheel torque to motor voltage through A.2.
//! * [`steering`]: phase 3's wheel-speed rules and the error check.
//! * [`controller`]: the three phases on the common and differential modes, one `step` per
//!   sample.
//! * [`service`]: the controller on the bus (`pipebot/nav` in; `pipebot/motor/cmd` and
//!   `pipebot/controller/status` out), hosted by the driver thread or its own process.

pub mod controller;
pub mod lqr;
pub mod motor;
pub mod pid;
pub mod schedule;
pub mod service;
pub mod steering;

pub use controller::{
    ControlInputs, ControlOutput, Controller, ControllerParams, MixMode, NonFinite, levelled_turn,
};
pub use motor::MotorInversion;
pub use pid::{Pid, PidGains};
pub use schedule::GainSchedule;
pub use service::{ControllerService, MissionStart, ServiceCounters, ServiceError, StartPipe};
pub use steering::{SteeringRule, Turn, TurnCheck, TurnStatus};
