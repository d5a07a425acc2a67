//! shapeservo-sim: the simulated world every experiment of the paper runs in.
//! See README.md for the model, the defaults and the numbers.

mod babble;
mod band;
mod body;
mod camera;
mod error;
mod objects;
mod occluder;
mod rng;
mod scenario;
mod world;

pub use babble::{BabbleSample, BabbleWalk, babble};
pub use camera::{
    Camera, Extrinsics, GRIPPER_RGB, MARKER_RGB, OBJECT_RGB, OCCLUDER_RGB, RenderedFrame, TABLE_RGB,
    VOID_RGB, WALL_RGB, label,
};
pub use error::SimError;
pub use objects::{Geometry, lattice_shape};
pub use occluder::{Occluder, OccluderState};
pub use scenario::{
    BabbleParams, CableParams, CameraParams, DepthNoise, EndCondition, GripperParams, Intrinsics,
    LoopParams, ObjectKind, ObjectParams, OccluderParams, OccluderSchedule, PlateParams, Scenario,
    SceneParams, SheetGrasp, SheetParams, SolverParams, Waypoint,
};
pub use rng::SplitMix;
pub use world::{StepReport, WorkspaceViolation, World, WorldSnapshot};
