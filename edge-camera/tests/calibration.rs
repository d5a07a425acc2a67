//! Hand-eye calibration on the sim: the gripper is moved to the 27 points of a
//! 10 × 10 × 7 cm grid, the marker is found in each rendered RGB-D frame (with the sim's
//! depth noise), and the camera's pose in the base frame is solved and compared with the
//! sim camera's own.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use nalgebra::Vector3;
use shapeservo_edge_camera::calibration::{locate_marker, solve_hand_eye};
use shapeservo_edge_camera::{HsvRange, rendered_to_frame};
use shapeservo_sim::{Camera, ObjectKind, OccluderSchedule, Scenario, World};

#[test]
fn the_camera_pose_is_found_from_the_gripper_marker_to_2_mm_and_half_a_degree() {
    // The cable's scene, and the sheet's with a camera moved 10 cm aside and 5 cm up.
    for (kind, camera_shift) in [(ObjectKind::Cable, Vector3::zeros()), (ObjectKind::Sheet, Vector3::new(0.1, 0.0, 0.05))] {
        let mut scenario = Scenario::default_for(kind);
        for (p, d) in scenario.camera.position_m.iter_mut().zip(camera_shift.iter()) {
            *p += d;
        }
        calibrate_on(&format!("{kind:?}"), &scenario);
    }
}

fn calibrate_on(name: &str, scenario: &Scenario) {
    let mut scenario = scenario.clone();
    scenario.occluder.schedule = OccluderSchedule::Off;
    let mut world = World::new(&scenario).unwrap();
    let camera = Camera::new(&scenario).unwrap();
    let start = world.gripper_position();
    let mut pairs = Vec::new();
    for dx in [-0.05, 0.0, 0.05] {
        for dy in [-0.05, 0.0, 0.05] {
            for dz in [-0.02, 0.015, 0.05] {
                // Slowly, as `calibrate` moves the arm: 0.5 s per move.
                let target = start + Vector3::new(dx, dy, dz);
                for step in 0..10 {
                    let u = (target - world.gripper_position()) / (0.05 * f64::from(10 - step));
                    world.step(u, 0.05).unwrap();
                }
                let frame = rendered_to_frame(&camera.render(&world, world.occluder_state()).unwrap(), 0, 0).unwrap();
                let seen = locate_marker(&frame, &HsvRange::SIM_MARKER, 20, scenario.gripper.marker_radius_m).unwrap();
                pairs.push((world.gripper_position(), seen));
            }
        }
    }
    let fit = solve_hand_eye(&pairs).unwrap();
    let truth = world.camera_from_world().inverse();
    let position_error = (fit.base_from_camera.translation.vector - truth.translation.vector).norm();
    let angle_error = fit.base_from_camera.rotation.angle_to(&truth.rotation).to_degrees();
    println!("{name}, {} poses: rms residual {:.2} mm, camera position off by {:.2} mm, rotation by {:.3}°", pairs.len(), 1e3 * fit.rms_m, 1e3 * position_error, angle_error);
    assert!(fit.rms_m < 0.001, "{name}: {fit:?}");
    assert!(position_error < 0.002 && angle_error < 0.5, "{name}: {position_error} m, {angle_error}°");
    // A frame without the marker: refused, not a guess.
    let blank = shapeservo_edge_camera::RgbdFrame { rgb: vec![0; frame_len(&camera)], ..rendered_frame(&camera, &world) };
    let err = locate_marker(&blank, &HsvRange::SIM_MARKER, 20, 0.01).unwrap_err();
    assert!(err.to_string().contains("fewer than 20"), "{err}");
}

fn rendered_frame(camera: &Camera, world: &World) -> shapeservo_edge_camera::RgbdFrame {
    rendered_to_frame(&camera.render(world, world.occluder_state()).unwrap(), 0, 0).unwrap()
}

fn frame_len(camera: &Camera) -> usize {
    let k = camera.intrinsics();
    3 * (k.width * k.height) as usize
}
