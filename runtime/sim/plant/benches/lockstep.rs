//! Lockstep speed: simulated seconds per wall second of the physical plant at a 1 kHz step
//! (goal: at least 100× real time). Each iteration simulates one second (1000 steps, 10
//! substeps each), so the reported time per iteration is wall seconds per simulated second.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pipebot_plant::lockstep::Lockstep;
use pipebot_plant::plant::{PhysicalPlantParams, PlantNoise};
use pipebot_plant_api::WheelDrive;
use pipebot_wire::MotorMode;

fn bench(c: &mut Criterion) {
    let params = PhysicalPlantParams {
        noise: Some(PlantNoise::bmi160(1)),
        ..PhysicalPlantParams::straight(10_000.0, 0.3556, 1.0, -0.3)
    };
    let drive = [WheelDrive {
        mode: MotorMode::Drive,
        duty: 0.75,
        voltage_v: 9.0,
    }; 3];
    let mut ls = Lockstep::physical(params, 0.001);
    c.bench_function("lockstep: 1 simulated second (1 kHz)", |b| {
        b.iter(|| {
            ls.run_for(1.0, black_box(&drive));
            black_box(ls.plant().state().s_m)
        })
    });
    // Print the ratio once, for the record.
    let start = std::time::Instant::now();
    let mut ls = Lockstep::physical(PhysicalPlantParams::default(), 0.001);
    ls.run_for(20.0, &drive);
    let wall = start.elapsed().as_secs_f64();
    println!(
        "lockstep: {:.0}× real time (20 s simulated in {:.3} s)",
        20.0 / wall,
        wall
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
