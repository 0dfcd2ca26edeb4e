//! The daemon's real-time missions and start-ups against the virtual MCU over a pty, in one
//! test binary so that they run side by side.
//!
//! Each of them waits on the robot's real time (a mission of 60–95 s, fifty start-ups; the
//! schema check's mission measures the water at two stops) and
//! leaves the CPU mostly idle; as five binaries they ran one after the other and took 392 s of
//! the runtime package's 520 s of tests (`cargo test -p pipebot`, 2026-12-24, two cores). In
//! one binary the test harness runs them on its threads at once. Nothing in them depends on
//! running alone: each has its own bus root, temporary directory and virtual MCU, and judges
//! the samples' own stamps and counts, never a wall-clock margin (they were written to pass
//! with both cores busy).
//!
//! Run one with `cargo test -p pipebot --test missions sim_mission` (the module's name).

mod consecutive_missions;
mod fault_tolerance;
mod foxglove;
mod schema_mission;
mod schema_valid;
mod sim_mission;
mod soak;
mod split_processes;
mod startup_kill;
