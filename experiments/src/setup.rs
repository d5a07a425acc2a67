//! What every experiment on an object is set up with: the control period, and the camera
//! edge's configuration and features for the object.

use anyhow::Context;
use shapeservo_edge_camera::node::NodeConfig;
use shapeservo_shape::{BasisKind, FeatureSpec, FitMethod, ShapeKind, SurfaceFrame};
use shapeservo_sim::Scenario as SimScenario;

use crate::scenario::Object;

/// Control period, s (the paper's 10 Hz).
pub const PERIOD_S: f64 = shapeservo_cell::CONTROL_PERIOD_S;
/// Hidden share of a plate taken as seen and interpolated (3 of 32 points).
pub const SELF_OCCLUSION_FRACTION: f64 = 0.1;
/// The same for the sheet (8 of 32 sites). Only sites that no occluder hides are
/// interpolated (`ExtractedShape::self_occluded`): near the demonstrated poses the gripper
/// covers up to 5 of the sites around the corner it holds, and with 6 allowed, a pose of
/// Exp3's seed 1 kept 7 sites hidden by the gripper and the sheet's own bend with nothing
/// else in view, so that the planner waited 50 ticks at rest for a frame seen whole
/// (`dump_servo sheet spn 1`, built with this constant at 0.2).
pub const SHEET_SELF_OCCLUSION_FRACTION: f64 = 0.25;
/// The least share of the sheet's sites seen, and of the prior's points supported by what
/// is seen, for a frame to be usable (the camera edge's defaults are 0.3). An occluder
/// hides the sites within half a site spacing of it as well (the plane fitted at a site
/// it cuts is off), so under the default occluder up to 27 of the 32 sites are filled;
/// with 0.3, such frames were dropped, the next one had no prediction to fill it and was
/// filled by holding the last shape, and the planner's error jumped by up to 4× the
/// threshold (Exp3's CM3, seeds 1–5, `dump_servo sheet spn S`, built with this constant at
/// 0.3).
pub const SHEET_MIN_SEEN_FRACTION: f64 = 0.15;

/// Points of the sheet's start pose its frame is calibrated on.
const DENSE_SHEET_POINTS: usize = 256;

/// The camera edge's settings for `object` in `sim`: the sim's colours and Table 3's
/// features for its kind (rigid features for the plate).
pub fn camera_config(object: Object, sim: &SimScenario) -> anyhow::Result<NodeConfig> {
    let mut config = NodeConfig::for_sim(sim);
    // The robot's wrist always covers a few grid points of the sheet or the plate from
    // this camera; those are interpolated instead of leaving the object on a hold prior.
    match object {
        Object::Sheet => {
            config.fusion.interpolate_up_to_fraction = SHEET_SELF_OCCLUSION_FRACTION;
            config.extraction.min_visible_fraction = SHEET_MIN_SEEN_FRACTION;
            config.fusion.min_supported_fraction = SHEET_MIN_SEEN_FRACTION;
        }
        Object::Plate => config.fusion.interpolate_up_to_fraction = SELF_OCCLUSION_FRACTION,
        Object::Cable | Object::Loop => {}
    }
    config.features = Some(servo_spec(object, sim)?);
    config.validate()?;
    Ok(config)
}

/// The features the experiments servo on.
///
/// - Cable: Table 3's centerline features (LSM, Bernstein, n = 5).
/// - Loop: LSM with the periodic trigonometric basis, n = 3. Table 3's contour features
///   (MLS, the trigonometric basis of eq. (6) as written, PCA to one column) are of order
///   10³ on the sim's loop and moved by 18 % between two frames 1 mm apart, which no
///   Jacobian estimator can follow.
/// - Sheet: LSM with the polynomial basis, n_x = n_y = 1, fitted as z' = f(x', y') in the
///   sheet's own frame (calibrated once on the start pose) and normalised by its extent
///   there; the camera edge samples the sheet at that frame's fixed sites.
/// - Plate: Table 3's rigid features.
pub fn servo_spec(object: Object, sim: &SimScenario) -> anyhow::Result<FeatureSpec> {
    let n = sim.sample_points;
    let mut p = match object {
        Object::Cable => FeatureSpec::table3(ShapeKind::Centerline).params().clone(),
        Object::Loop => {
            let mut p = FeatureSpec::table3(ShapeKind::Contour).params().clone();
            p.method = FitMethod::Lsm;
            p.basis = BasisKind::TrigonometricPeriodic;
            p.order = 3;
            p.support_radius = None;
            p.pca_components = None;
            p
        }
        Object::Sheet => {
            let mut p = FeatureSpec::table3(ShapeKind::Surface).params().clone();
            p.method = FitMethod::Lsm;
            p.support_radius = None;
            p.pca_components = None;
            // The sheet's frame, calibrated once at set-up on its start pose.
            let points = shapeservo_sim::World::new(sim)?.object_points_camera(DENSE_SHEET_POINTS)?;
            p.surface_frame = Some(SurfaceFrame::calibrate(&points).context("the sheet spans no area in the camera's view")?);
            // n_x = n_y = 1, not Table 3's 2 (see the experiments README for both measured).
            p.order = 1;
            p.order_y = Some(1);
            p.normalisation = None;
            p
        }
        Object::Plate => FeatureSpec::table3(ShapeKind::Rigid).params().clone(),
    };
    p.num_points = n;
    Ok(FeatureSpec::new(p)?)
}

