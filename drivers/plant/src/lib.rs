//! The physical plant of pipebot's simulator, after the paper's appendix A: gear motors
//! ([`motor`], A.2), drag against the relative flow speed ([`drag`], table 3), the arms and
//! wheel contact ([`arms`]), the energy and range planner ([`planner`], section 3.3), the
//! robot dynamics behind the virtual MCU ([`plant`], A.3–A.5), the true network against the
//! robot's map and obstacles with a height ([`network`]), the rangefinder's beam, noise and
//! dropouts ([`sensors`]) and lockstep stepping ([`lockstep`]).
#![forbid(unsafe_code)]

pub mod arms;
pub mod drag;
pub mod lockstep;
pub mod motor;
pub mod network;
pub mod planner;
pub mod plant;
pub mod sensors;

pub use arms::ArmParams;
pub use drag::DragModel;
pub use lockstep::Lockstep;
pub use motor::{GearMotor, GearMotorParams};
pub use network::{MapPerturbation, Obstacle};
pub use planner::{PlanParams, PlanReport, SegmentPlan, plan, plan_uniform};
pub use plant::{PhysicalPlant, PhysicalPlantParams, PlantNoise, PlantState};
pub use sensors::SonarNoise;
