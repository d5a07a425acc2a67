//! The feature extractor: everything a spec allows is precomputed in `new`; `extract` then
//! works on preallocated buffers only.

use crate::curve::CurveOperator;
use crate::error::FitError;
use crate::resample::resample_polyline_into;
use crate::rigid::RigidFitter;
use crate::spec::{FeatureSpec, ShapeKind};
use crate::surface::SurfaceFitter;
use nalgebra::Point3;

// The surface fitter's scratch buffers make it the large variant; one engine per extractor.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Engine {
    Curve(CurveOperator),
    Surface(SurfaceFitter),
    Rigid(RigidFitter),
}

/// Turns N ordered points into the feature vector s of its [`FeatureSpec`].
///
/// Feature layout (the planner and predictor rely on it):
/// - curve LSM: s = [p_0ᵀ, …, p_nᵀ]ᵀ, p_j ∈ R³ (eq. 65), so s[3j + axis];
/// - curve MLS: s = vec(Π̃), Π̃ = (Π − Π̄)V ∈ R^{3(n+1)×m} column-major (Π̄ = 0 unless the
///   spec stores a PCA mean), so s[3(n+1)c + 3j + axis];
/// - surface LSM: s = [q_00, q_01, …, q_{n_x n_y}] (eq. 80), index j(n_y+1)+l;
/// - surface MLS: s = vec(Π̃), Π̃ ∈ R^{(n_x+1)(n_y+1)×m} column-major;
/// - rigid: s = [a_0ᵀ, …, a_nᵀ]ᵀ, the anchor means.
#[derive(Debug, Clone)]
pub struct FeatureExtractor {
    spec: FeatureSpec,
    engine: Engine,
    /// Resampled points for [`FeatureExtractor::extract_polyline`].
    resampled: Vec<Point3<f64>>,
}

impl FeatureExtractor {
    /// Precomputes the fit: for curves the whole linear map from points to features (QR per
    /// MLS window), for surfaces the buffers of the per-frame solve.
    pub fn new(spec: &FeatureSpec) -> Result<Self, FitError> {
        let engine = match spec.kind() {
            ShapeKind::Centerline | ShapeKind::Contour => Engine::Curve(CurveOperator::new(spec)?),
            ShapeKind::Surface => Engine::Surface(SurfaceFitter::new(spec)?),
            ShapeKind::Rigid => Engine::Rigid(RigidFitter::new(spec)),
        };
        Ok(FeatureExtractor {
            spec: spec.clone(),
            engine,
            resampled: vec![Point3::origin(); spec.num_points()],
        })
    }

    pub fn spec(&self) -> &FeatureSpec {
        &self.spec
    }

    /// p = `spec().feature_dim()`.
    pub fn feature_dim(&self) -> usize {
        self.spec.feature_dim()
    }

    /// Fits N ordered points (equidistant along the curve for curves; any order for
    /// surfaces) into `features_out` (length p). Does not allocate. After an error the
    /// content of `features_out` is unspecified: do not use it.
    pub fn extract(&mut self, points: &[Point3<f64>], features_out: &mut [f64]) -> Result<(), FitError> {
        let n = self.spec.num_points();
        if points.len() != n {
            return Err(FitError::PointCount { expected: n, got: points.len() });
        }
        let p = self.spec.feature_dim();
        if features_out.len() != p {
            return Err(FitError::FeatureCount { expected: p, got: features_out.len() });
        }
        if let Some(index) = points.iter().position(|c| !(c.x.is_finite() && c.y.is_finite() && c.z.is_finite())) {
            return Err(FitError::NonFiniteInput { index });
        }
        match &mut self.engine {
            Engine::Curve(op) => op.apply(points, features_out),
            Engine::Surface(fitter) => fitter.apply(points, features_out)?,
            Engine::Rigid(fitter) => fitter.apply(points, features_out),
        }
        if features_out.iter().any(|v| !v.is_finite()) {
            return Err(FitError::NonFiniteResult);
        }
        Ok(())
    }

    /// Like [`FeatureExtractor::extract`], for an ordered polyline of any length: it is first
    /// resampled to N equidistant points (closed for contours). Does not allocate.
    pub fn extract_polyline(&mut self, polyline: &[Point3<f64>], features_out: &mut [f64]) -> Result<(), FitError> {
        if !self.spec.kind().is_curve() {
            return Err(FitError::Unsupported { kind: self.spec.kind(), reason: "only curves are resampled" });
        }
        let closed = self.spec.kind() == ShapeKind::Contour;
        let mut resampled = std::mem::take(&mut self.resampled);
        let result = resample_polyline_into(polyline, closed, &mut resampled)
            .and_then(|()| self.extract(&resampled, features_out));
        self.resampled = resampled;
        result
    }

    /// Convenience: allocates and returns s.
    pub fn features(&mut self, points: &[Point3<f64>]) -> Result<Vec<f64>, FitError> {
        let mut out = vec![0.0; self.spec.feature_dim()];
        self.extract(points, &mut out)?;
        Ok(out)
    }

    /// Rebuilds the N points from features: curves at ρ_i (eq. 2 / eq. 11 with σ̂ = Π̃Vᵀ),
    /// rigid from the template. Surfaces need their sites: use
    /// [`FeatureExtractor::reconstruct_surface`].
    pub fn reconstruct(&self, features: &[f64]) -> Result<Vec<Point3<f64>>, FitError> {
        self.check_features(features)?;
        match &self.engine {
            Engine::Curve(op) => Ok(op.reconstruct(features)),
            Engine::Rigid(fitter) => fitter.reconstruct(features),
            Engine::Surface(_) => Err(FitError::Unsupported {
                kind: ShapeKind::Surface,
                reason: "a surface is z = f(x, y); use reconstruct_surface with the sites",
            }),
        }
    }

    /// Rebuilds a surface at `sites` (their x, y; z is replaced by f(x, y)). For MLS the
    /// sites must be the N points the features were fitted on, in order.
    pub fn reconstruct_surface(&self, features: &[f64], sites: &[Point3<f64>]) -> Result<Vec<Point3<f64>>, FitError> {
        self.check_features(features)?;
        match &self.engine {
            Engine::Surface(fitter) => fitter.reconstruct_at(features, sites),
            _ => Err(FitError::Unsupported { kind: self.spec.kind(), reason: "not a surface spec" }),
        }
    }

    /// mean_i ‖c_i − ĉ_i‖ after fitting and rebuilding `points` (§VII-C's error measure).
    pub fn fitting_error(&mut self, points: &[Point3<f64>]) -> Result<f64, FitError> {
        let s = self.features(points)?;
        let rebuilt = match self.spec.kind() {
            ShapeKind::Surface => self.reconstruct_surface(&s, points)?,
            _ => self.reconstruct(&s)?,
        };
        mean_distance(points, &rebuilt)
    }

    fn check_features(&self, features: &[f64]) -> Result<(), FitError> {
        let p = self.spec.feature_dim();
        if features.len() != p {
            return Err(FitError::FeatureCount { expected: p, got: features.len() });
        }
        if features.iter().any(|v| !v.is_finite()) {
            return Err(FitError::InvalidArgument("features contain non-finite values".into()));
        }
        Ok(())
    }
}

/// mean_i ‖a_i − b_i‖.
pub fn mean_distance(a: &[Point3<f64>], b: &[Point3<f64>]) -> Result<f64, FitError> {
    if a.len() != b.len() || a.is_empty() {
        return Err(FitError::PointCount { expected: a.len(), got: b.len() });
    }
    Ok(a.iter().zip(b).map(|(p, q)| (p - q).norm()).sum::<f64>() / a.len() as f64)
}
