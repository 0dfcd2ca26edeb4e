//! The physical plant of pipebot's simulator, after the paper's appendix A: gear motors
//! ([`motor`], A.2), drag against the relative flow speed ([`drag`], table 3), the arms and
//! wheel contact ([`arms`]), the energy and range planner ([`planner`], section 3.3).
#![forbid(unsafe_code)]

pub mod arms;
pub mod drag;
pub mod motor;
pub mod planner;

pub use arms::ArmParams;
pub use drag::DragModel;
pub use motor::{GearMotor, GearMotorParams};
pub use planner::{PlanParams, PlanReport, SegmentPlan, plan, plan_uniform};
