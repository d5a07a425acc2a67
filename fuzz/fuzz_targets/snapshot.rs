//! The robot edge's world snapshot as the camera edge receives it: any bytes are rendered
//! or refused with a typed error, never a panic.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use shapeservo_sim::{Camera, ObjectKind, Scenario};

fn camera() -> &'static Camera {
    static CAMERA: OnceLock<Camera> = OnceLock::new();
    CAMERA.get_or_init(|| Camera::new(&Scenario::default_for(ObjectKind::Cable)).expect("the default scenario's camera"))
}

fuzz_target!(|data: &[u8]| {
    let mut state = shapeservo_protocol::samples::world_state();
    state.snapshot = data.to_vec();
    let _ = shapeservo_edge_camera::pipeline::render_world_state(camera(), &state, 0);
});
