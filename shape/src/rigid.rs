//! Rigid-object features: anchor points that move rigidly with the object.
//!
//! The N ordered points are split into `order + 1` consecutive groups of (nearly) equal
//! size; the features are the groups' means, 3(order+1) numbers. Their mean weighted by
//! group size is the object's centroid; with three or more non-collinear anchors they also fix its
//! orientation. A rigid motion (R, t) of the object maps every anchor a to R a + t, so the
//! features respond linearly to the translation a 3-DOF end effector commands, and the
//! planner's Jacobian of eq. (55) is constant for pure translation.

use crate::error::FitError;
use crate::spec::FeatureSpec;
use nalgebra::{Matrix3, Point3, Vector3};

#[derive(Debug, Clone)]
pub(crate) struct RigidFitter {
    /// [start, end) of each group.
    groups: Vec<(usize, usize)>,
    template: Option<Vec<Point3<f64>>>,
}

impl RigidFitter {
    pub(crate) fn new(spec: &FeatureSpec) -> Self {
        let n = spec.num_points();
        let g = spec.order() + 1;
        let groups = (0..g).map(|k| (k * n / g, (k + 1) * n / g)).collect();
        let template = spec
            .rigid_template()
            .map(|t| t.iter().map(|c| Point3::new(c[0], c[1], c[2])).collect());
        RigidFitter { groups, template }
    }

    pub(crate) fn apply(&self, points: &[Point3<f64>], out: &mut [f64]) {
        for (&(a, b), s) in self.groups.iter().zip(out.chunks_exact_mut(3)) {
            let mut sum = Vector3::zeros();
            for p in &points[a..b] {
                sum += p.coords;
            }
            let mean = sum / (b - a) as f64;
            s.copy_from_slice(mean.as_slice());
        }
    }

    /// The template moved by the rigid transform that best maps its anchors onto the
    /// features' anchors (Kabsch, least squares over the anchors).
    pub(crate) fn reconstruct(&self, features: &[f64]) -> Result<Vec<Point3<f64>>, FitError> {
        let Some(template) = &self.template else {
            return Err(FitError::Calibration(
                "rigid reconstruction needs a template (FeatureSpec::with_rigid_template)".into(),
            ));
        };
        let mut src = vec![0.0; features.len()];
        self.apply(template, &mut src);
        let anchors = |s: &[f64]| -> Vec<Vector3<f64>> {
            s.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect()
        };
        let (a, b) = (anchors(&src), anchors(features));
        let count = a.len() as f64;
        let ca = a.iter().sum::<Vector3<f64>>() / count;
        let cb = b.iter().sum::<Vector3<f64>>() / count;
        let mut h = Matrix3::zeros();
        for (pa, pb) in a.iter().zip(&b) {
            h += (pa - ca) * (pb - cb).transpose();
        }
        let svd = h.svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
            return Err(FitError::Singular { context: "rigid alignment" });
        };
        let v = v_t.transpose();
        // Guard against a reflection when the anchors are (nearly) planar.
        let det = (v * u.transpose()).determinant();
        let fix = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, det.signum()));
        let r = v * fix * u.transpose();
        let t = cb - r * ca;
        Ok(template.iter().map(|p| Point3::from(r * p.coords + t)).collect())
    }
}
