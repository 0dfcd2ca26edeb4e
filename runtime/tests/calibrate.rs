//! `pipebot calibrate` against the virtual MCU: a motor with swapped leads and a tilted IMU
//! are found, and a known wiring fault keeps the motors from arming.

use std::time::Duration;

use pipebot::calibrate::{Options, measure};
use pipebot_config::Config;
use pipebot_system_tests::TestBus;
use pipebot_system_tests::hil::{Rig, RigOptions};
use pipebot_vmcu::{SimplePlant, SimplePlantParams, VirtualMcu, VmcuConfig};
use pipebot_wire::MotorMode;

fn raw_config() -> Config {
    let mut c = Config::default();
    c.imu.fast_offset_compensation = false;
    c
}

#[test]
fn calibration_finds_a_swapped_motor_and_the_imu_tilt() {
    let bus = TestBus::new();
    let mut config = raw_config();
    let mut vcfg = VmcuConfig::from_config(&config);
    vcfg.motor_polarity = [1, -1, 1];
    let mut plant = SimplePlantParams::from_config(&config);
    plant.mounting_rpy_deg = [8.0, -4.0, 0.0];
    let vmcu = VirtualMcu::spawn(vcfg, Box::new(SimplePlant::new(plant))).unwrap();
    config.link.port = vmcu.port_path().display().to_string();
    let b = bus.open("calibrate");
    let mut node = pipebot_node::McuNode::new(&b, &config).unwrap();
    let cal = measure(&mut node, &b, &Options::default(), 0.0).unwrap();

    assert_eq!(cal.polarity, [1, -1, 1], "counts {:?}", cal.counts);
    assert!(cal.ok(), "{:?}", cal.faults);
    assert!(
        (cal.mounting_rpy_deg[0] - 8.0).abs() < 0.5,
        "{:?}",
        cal.mounting_rpy_deg
    );
    assert!(
        (cal.mounting_rpy_deg[1] + 4.0).abs() < 0.5,
        "{:?}",
        cal.mounting_rpy_deg
    );

    // The file it writes is a valid calibration layer that corrects the configuration.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("cal.toml"), cal.to_toml("test")).unwrap();
    std::fs::write(
        dir.path().join("pipebot.toml"),
        "[calibration]\nfile = \"cal.toml\"\n",
    )
    .unwrap();
    let loaded = Config::load_with_env(Some(&dir.path().join("pipebot.toml")), Vec::new()).unwrap();
    assert_eq!(loaded.config.motor.polarity, [1, -1, 1]);
    assert!((loaded.config.imu.mounting_rpy_deg[0] - 8.0).abs() < 0.5);
    assert_eq!(loaded.calibration, Some(dir.path().join("cal.toml")));
}

#[test]
fn a_known_wiring_fault_keeps_the_motors_braked() {
    let bus = TestBus::new();
    let mut c = raw_config();
    c.motor.wiring_fault = [false, true, false];
    let mut rig = Rig::start(&bus, RigOptions::new(c));
    rig.wait_streaming();
    rig.armed = true;
    rig.command = Some([5.0, 5.0, 5.0]);
    rig.run_for(Duration::from_millis(400));
    let log = rig.vmcu.motor_log();
    assert!(!log.is_empty());
    assert!(
        log.iter()
            .all(|e| e.outputs.iter().all(|o| o.mode != MotorMode::Drive)),
        "a motor was driven despite a known wiring fault"
    );
    assert_eq!(rig.wheels.last().unwrap().gated, 1);
}
