//! The pipe frame after a completed turn lies as the map's exit straight does: a horizontal
//! bend in a sloped main keeps the slope (its turn about the sloped frame's own z alone would
//! level the frame and turn the pitch into roll), a vertical bend is the turn itself.

use std::f64::consts::FRAC_PI_2;

use nalgebra::{UnitQuaternion, Vector3};
use pipebot_controller::levelled_turn;
use pipebot_core::euler_zyx;

fn pipe(inclination_deg: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -inclination_deg.to_radians())
}

/// (roll, inclination + uphill, heading) of a pipe frame, degrees.
fn lie(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let (roll, pitch, yaw) = euler_zyx(q);
    (roll.to_degrees(), -pitch.to_degrees(), yaw.to_degrees())
}

#[test]
fn a_horizontal_bend_in_a_sloped_main_keeps_the_slope() {
    let left = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2);
    let from = 8f64.to_radians();
    let (roll, incl, heading) = lie(&(pipe(8.0) * levelled_turn(&left, from, from)));
    assert!(roll.abs() < 1e-9, "roll {roll}°");
    assert!((incl - 8.0).abs() < 1e-9, "inclination {incl}°");
    assert!((heading - 90.0).abs() < 1e-9, "heading {heading}°");
    // The plain composition: level, and the slope turned into a roll of 8°.
    let (roll, incl, _) = lie(&(pipe(8.0) * left));
    assert!(
        incl.abs() < 1e-9 && (roll.abs() - 8.0).abs() < 1e-9,
        "{roll}° {incl}°"
    );
    // Onto an exit straight of another slope: that slope.
    let (roll, incl, heading) = lie(&(pipe(8.0) * levelled_turn(&left, from, -3f64.to_radians())));
    assert!(roll.abs() < 1e-9 && (incl + 3.0).abs() < 1e-9 && (heading - 90.0).abs() < 1e-9);
}

#[test]
fn a_vertical_bend_is_its_own_turn_and_an_unknown_slope_changes_nothing() {
    // Up 10° (about −y) from level onto +10°: exactly the turn.
    let up = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -10f64.to_radians());
    let l = levelled_turn(&up, 0.0, 10f64.to_radians());
    assert!(l.angle_to(&up) < 1e-12, "{l:?} against {up:?}");
    // Up a riser: from +5° to vertical, the heading taken from the side axis.
    let riser = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -85f64.to_radians());
    let l = levelled_turn(&riser, 5f64.to_radians(), FRAC_PI_2);
    assert!(l.angle_to(&riser) < 1e-9, "{l:?} against {riser:?}");
    let left = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2);
    assert_eq!(levelled_turn(&left, f64::NAN, 0.1), left);
    assert_eq!(levelled_turn(&left, 0.1, f64::NAN), left);
}
