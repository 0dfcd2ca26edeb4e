//! The watchdog of pipebot: the one component that arms the motors (`pipebot/safety`), and the
//! one that gets a stuck robot out of trouble or stops it safely.
//!
//! * **Arming**: `pipebot/safety` at a fixed rate (`watchdog.rate_hz`); the motor driver brakes
//!   without a fresh armed sample, so a dead watchdog stops the wheels.
//! * **Stuck detection** ([`stuck`]): stall (every wheel still, one driven hard and drawing
//!   current — measured where the L298N sense pins are wired, else estimated from the motor
//!   model), slip (odometry moving while the wall ahead does not close at a matching rate),
//!   no progress along a travelling mission.
//! * **Recovery** ([`recovery`]): settle stabilised, back off, rock (from a configured attempt
//!   on), retry with more effort; bounded attempts with a growing pause; then a stabilised
//!   settle and a safe stop (braked, alarm raised, the mission failed with reason and
//!   position). The watchdog only *asks*: each step's speed and effort go out in
//!   `pipebot/safety`, and the navigator, the single source of motion intent, commands them.
//! * **Failsafes**, each with a configured [`FailsafeAction`](pipebot_config::FailsafeAction)
//!   (warn, pause, safe stop): dead component (heartbeats), serial link down or the MCU silent,
//!   MCU reset, frozen/saturated/silent IMU, rangefinder silent where the map expects an echo,
//!   encoder dropout, attitude beyond limits, battery range below the way out plus margin
//!   ([`battery`]), a failed estimator (an attitude or pose with a non-finite number, or an
//!   attitude that stays invalid while the IMU streams: acted on as a failed IMU).
//!
//! [`Watchdog`] is pure logic over the samples' own stamps (lockstep-testable);
//! [`WatchdogService`] is its bus side.

pub mod battery;
pub mod persist;
pub mod recovery;
mod service;
pub mod stuck;
mod watchdog;

pub use service::WatchdogService;
pub use watchdog::{Transition, Watchdog, WatchdogStats};
