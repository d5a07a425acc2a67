//! The PCA basis of an MLS spec, fitted once on calibration shapes (§III-B).

use nalgebra::Point3;

use crate::error::FitError;
use crate::extractor::FeatureExtractor;
use crate::pca;
use crate::spec::{FeatureSpec, FitMethod, ShapeKind};

impl FeatureSpec {
    /// Fits the PCA of an MLS spec once, on calibration shapes (each N ordered points), and
    /// returns the spec with it stored: Π̄, the mean of their augmented features Π_k
    /// (eqs. 18, 22), and V, the m leading right singular vectors of the stacked deviations
    /// [Π_1 − Π̄; …; Π_K − Π̄]. Centring on the calibration mean matrix, not on a mean over
    /// the rows of one Π (which mix coefficients and axes), keeps the large, basis-dependent
    /// part of the local coefficients out of the m columns. Each column's sign is fixed so
    /// that its entries sum to a positive number (or, if they sum to ~0, its largest entry
    /// is positive).
    ///
    /// For LSM and rigid specs, which have no PCA, this returns the spec unchanged.
    pub fn with_pca_from(&self, shapes: &[Vec<Point3<f64>>]) -> Result<FeatureSpec, FitError> {
        if self.params().method != FitMethod::Mls || self.params().kind == ShapeKind::Rigid {
            return Ok(self.clone());
        }
        if shapes.is_empty() {
            return Err(FitError::Calibration("no calibration shapes for the PCA basis".into()));
        }
        let n = self.params().num_points;
        let m = self.params().pca_components.unwrap_or(1);
        // Π of each shape, from an extractor that keeps all N columns (V = I).
        let mut full = self.params().clone();
        full.pca_components = Some(n);
        full.pca_basis = Some(pca::identity(n));
        full.pca_mean = None;
        let full = FeatureSpec::new(full)?;
        let mut extractor = FeatureExtractor::new(&full)?;
        let rows = full.feature_dim() / n;
        let mut pis = Vec::with_capacity(shapes.len());
        let mut pi = vec![0.0; full.feature_dim()];
        for shape in shapes {
            extractor.extract(shape, &mut pi)?;
            // vec(Π) is column-major: column k is pi[rows*k .. rows*(k+1)].
            pis.push(nalgebra::DMatrix::from_column_slice(rows, n, &pi));
        }
        let mut mean = nalgebra::DMatrix::<f64>::zeros(rows, n);
        for p in &pis {
            mean += p;
        }
        mean /= pis.len() as f64;
        let mut gram = nalgebra::DMatrix::<f64>::zeros(n, n);
        for p in &pis {
            let centred = p - &mean;
            gram += centred.transpose() * &centred;
        }
        let basis = pca::leading_eigenvectors(gram, m)?;
        let mut params = self.params().clone();
        params.pca_basis = Some(basis);
        params.pca_mean = Some(mean.as_slice().to_vec());
        FeatureSpec::new(params)
    }
}
