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

/// The plant `pipebot run --sim` drives: [`PhysicalPlantParams::realistic`] on `route` with the
/// configuration's `[sim]` world (seed, map error, inertia error, actuation delay, obstacles).
/// The lockstep mission tests use the same, so a real-time run and a lockstep run of one seed
/// face the same world.
pub fn sim_params(
    config: &pipebot_config::Config,
    route: pipebot_route::RouteMap,
) -> PhysicalPlantParams {
    let sim = &config.sim;
    let mut params = PhysicalPlantParams::realistic(config, route, sim.seed);
    params.perturbation = (sim.map_error_fraction > 0.0).then(|| MapPerturbation {
        length_sigma_fraction: sim.map_error_fraction,
        ..MapPerturbation::new(sim.seed)
    });
    params.inertia_error_fraction = sim.inertia_error_fraction;
    params.actuation_delay_s = sim.actuation_delay_s;
    params.obstacles = sim
        .obstacles
        .iter()
        .map(|o| Obstacle {
            at_m: o.at_m,
            height_m: o.height_m,
        })
        .collect();
    params
}
