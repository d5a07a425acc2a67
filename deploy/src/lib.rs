//! The `shapeservo` command's building blocks, kept apart from `main.rs` so they can be
//! tested without a terminal.

pub mod arm;
pub mod babble;
pub mod calibrate;
pub mod dataset;
pub mod demo;
pub mod doctor;
pub mod fit;
pub mod hz;
pub mod model;
pub mod record;
pub mod ros2;
pub mod stack;
pub mod target;
pub mod topic;
pub mod workspace;
