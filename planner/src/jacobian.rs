//! The deformation Jacobian's type, shared by the estimators, the conditioning measures and
//! the controller.

use nalgebra::{Dyn, OMatrix, U3};

/// Deformation Jacobian, p×3: feature change per metre of robot displacement.
pub type Jacobian = OMatrix<f64, Dyn, U3>;
