//! Hand-eye calibration of the fixed camera: where it sits in the robot's base frame,
//! from the gripper marker seen at K gripper positions.
//!
//! Control needs no such calibration: the Jacobian is estimated online (§V), in whatever
//! frames the features and the gripper position come in. It is needed where points must be
//! put into the base frame: the workspace box drawn over the camera's view, the viewers'
//! `/tf` (`shapeservo record --camera-pose`), and anything that compares camera points
//! with the robot's position.
//!
//! [`locate_marker`] finds the marker's centre in one frame (camera frame, m);
//! [`solve_hand_eye`] fits the rigid transform from those camera points to the gripper's
//! base-frame positions (Kabsch: the SVD of the cross-covariance, with the reflection
//! removed) and reports the residual of every pair.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::error::CameraError;
use crate::frame::{Intrinsics, RgbdFrame};
use crate::mask::HsvRange;

/// The marker's centre in `frame` (camera frame, m), for a spherical marker of radius
/// `marker_radius_m`, from the pixels of its colour that have depth (at least `min_px`).
///
/// Each pixel is deprojected, and a sphere of the marker's radius is fitted to those
/// points (Gauss–Newton on the distance to the surface), so a face partly hidden (by the
/// gripper above it, or the object) still gives the centre. The points farther from the
/// first fit than three robust standard deviations (and 1 mm), such as the flying pixels at
/// the rim of a real depth image, are dropped and the sphere fitted again. It starts from
/// the pixels' centroid at their median depth, pushed back along the viewing ray by r/√2:
/// seen head-on, a sphere's visible face spreads evenly over its disc, so its median
/// depth lies r/√2 in front of the centre.
pub fn locate_marker(frame: &RgbdFrame, marker: &HsvRange, min_px: usize, marker_radius_m: f64) -> Result<Point3<f64>, CameraError> {
    if !(marker_radius_m.is_finite() && marker_radius_m >= 0.0) {
        return Err(CameraError::Calibration(format!("the marker radius must be ≥ 0, not {marker_radius_m} m")));
    }
    let (w, h) = (frame.width as usize, frame.height as usize);
    let mut pixels = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let (r, g, b) = (frame.rgb[3 * i], frame.rgb[3 * i + 1], frame.rgb[3 * i + 2]);
            let d = frame.depth_mm[i];
            if d > 0 && marker.contains_rgb(r, g, b) {
                pixels.push((u as f64, v as f64, f64::from(d) * frame.depth_scale_m));
            }
        }
    }
    marker_centre(&frame.intrinsics, &pixels, min_px, marker_radius_m)
}

/// [`locate_marker`]'s fit, on the marker's pixels already picked out: each `(u, v, z)`
/// with z its depth, m.
pub(crate) fn marker_centre(intrinsics: &Intrinsics, pixels: &[(f64, f64, f64)], min_px: usize, marker_radius_m: f64) -> Result<Point3<f64>, CameraError> {
    if pixels.len() < min_px.max(1) {
        return Err(CameraError::Calibration(format!(
            "the marker shows on {} pixels with depth, fewer than {min_px}",
            pixels.len()
        )));
    }
    let n = pixels.len() as f64;
    let (su, sv) = pixels.iter().fold((0.0, 0.0), |(su, sv), p| (su + p.0, sv + p.1));
    let mut depths: Vec<f64> = pixels.iter().map(|p| p.2).collect();
    depths.sort_by(f64::total_cmp);
    let surface = intrinsics.deproject(su / n, sv / n, depths[depths.len() / 2]);
    let start = Point3::from(surface.coords + surface.coords.normalize() * (marker_radius_m * std::f64::consts::FRAC_1_SQRT_2));
    if marker_radius_m == 0.0 {
        return Ok(start);
    }
    let mut points: Vec<Vector3<f64>> = pixels.iter().map(|&(u, v, z)| intrinsics.deproject(u, v, z).coords).collect();
    let first = fit_sphere(&points, marker_radius_m, start.coords);
    let off_surface = |p: &Vector3<f64>| ((p - first).norm() - marker_radius_m).abs();
    let mut distances: Vec<f64> = points.iter().map(off_surface).collect();
    distances.sort_by(f64::total_cmp);
    let limit = (3.0 * 1.4826 * distances[distances.len() / 2]).max(1e-3);
    points.retain(|p| off_surface(p) <= limit);
    let centre = if points.len() < min_px.max(4) { first } else { fit_sphere(&points, marker_radius_m, first) };
    if !centre.iter().all(|v| v.is_finite()) {
        return Err(CameraError::Calibration("the marker's pixels fit no sphere".into()));
    }
    Ok(Point3::from(centre))
}

/// The centre of the sphere of radius `r` nearest (least squares in the distance to its
/// surface) to `points`, by Gauss–Newton from `start`. Steps are capped at r, so a poor
/// start cannot throw it off.
fn fit_sphere(points: &[Vector3<f64>], r: f64, start: Vector3<f64>) -> Vector3<f64> {
    let mut c = start;
    for _ in 0..20 {
        let (mut jtj, mut jtf) = (Matrix3::zeros(), Vector3::zeros());
        for p in points {
            let d = p - c;
            let dist = d.norm();
            if dist < 1e-12 {
                continue;
            }
            // f = |p − c| − r, ∂f/∂c = −(p − c)/|p − c|.
            let j = -d / dist;
            jtj += j * j.transpose();
            jtf += j * (dist - r);
        }
        let Some(step) = jtj.lu().solve(&(-jtf)) else { break };
        let step = if step.norm() > r { step * (r / step.norm()) } else { step };
        c += step;
        if step.norm() < 1e-9 {
            break;
        }
    }
    c
}

/// The per-axis median of `views` (one marker centre per frame) and the farthest any view
/// lies from it; `None` for no views.
pub fn median_and_spread(views: &[Point3<f64>]) -> Option<(Point3<f64>, f64)> {
    if views.is_empty() {
        return None;
    }
    let median = |axis: usize| {
        let mut values: Vec<f64> = views.iter().map(|p| p[axis]).collect();
        values.sort_by(f64::total_cmp);
        let mid = values.len() / 2;
        if values.len().is_multiple_of(2) { 0.5 * (values[mid - 1] + values[mid]) } else { values[mid] }
    };
    let centre = Point3::new(median(0), median(1), median(2));
    let spread = views.iter().map(|p| (p - centre).norm()).fold(0.0, f64::max);
    Some((centre, spread))
}

/// The camera's pose in the base frame, and how well it fits.
#[derive(Debug, Clone, PartialEq)]
pub struct HandEye {
    /// Maps camera-frame points into the base frame.
    pub base_from_camera: Isometry3<f64>,
    /// Each pair's distance after the fit, m.
    pub residuals_m: Vec<f64>,
    /// Their root mean square, m.
    pub rms_m: f64,
}

/// Fits `base ≈ R · camera + t` to the pairs (base-frame gripper position, camera-frame
/// marker position). Refuses fewer than four pairs, non-finite values, and positions that
/// do not span 3D (all on a line or in a plane leave the rotation undetermined): the
/// smallest spread of either set must be at least 1 % of its largest.
pub fn solve_hand_eye(pairs: &[(Point3<f64>, Point3<f64>)]) -> Result<HandEye, CameraError> {
    if pairs.len() < 4 {
        return Err(CameraError::Calibration(format!("{} poses: at least 4, not all in one plane", pairs.len())));
    }
    if pairs.iter().any(|(b, c)| !b.coords.iter().chain(c.coords.iter()).all(|v| v.is_finite())) {
        return Err(CameraError::Calibration("a pose has a non-finite coordinate".into()));
    }
    let n = pairs.len() as f64;
    let base_mean = pairs.iter().fold(Vector3::zeros(), |s, (b, _)| s + b.coords) / n;
    let camera_mean = pairs.iter().fold(Vector3::zeros(), |s, (_, c)| s + c.coords) / n;
    let spread = |points: &mut dyn Iterator<Item = Vector3<f64>>| {
        let cov = points.fold(Matrix3::zeros(), |s, d| s + d * d.transpose());
        let sv = cov.svd(false, false).singular_values;
        (sv.min(), sv.max())
    };
    for (what, (least, most)) in [
        ("gripper positions", spread(&mut pairs.iter().map(|(b, _)| b.coords - base_mean))),
        ("marker positions", spread(&mut pairs.iter().map(|(_, c)| c.coords - camera_mean))),
    ] {
        if !(least >= 1e-4 * most && most > 0.0) {
            return Err(CameraError::Calibration(format!(
                "the {what} do not span 3D (spreads {:.2e} to {:.2e} m²): move the gripper out of one plane",
                least, most
            )));
        }
    }
    // Cross-covariance H = Σ (c − c̄)(b − b̄)ᵀ; R = V·diag(1, 1, det(V·Uᵀ))·Uᵀ.
    let h = pairs.iter().fold(Matrix3::zeros(), |s, (b, c)| s + (c.coords - camera_mean) * (b.coords - base_mean).transpose());
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(CameraError::Calibration("the SVD did not converge".into()));
    };
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let translation = base_mean - rotation * camera_mean;
    let base_from_camera = Isometry3::from_parts(Translation3::from(translation), rotation);
    let residuals_m: Vec<f64> = pairs.iter().map(|(b, c)| (base_from_camera * c - b).norm()).collect();
    let rms_m = (residuals_m.iter().map(|r| r * r).sum::<f64>() / n).sqrt();
    Ok(HandEye { base_from_camera, residuals_m, rms_m })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn truth() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.4, -0.9, 0.7),
            UnitQuaternion::from_euler_angles(-2.0, 0.1, 0.3),
        )
    }

    fn cube(half: f64) -> Vec<Point3<f64>> {
        let mut out = Vec::new();
        for x in [-half, half] {
            for y in [-half, half] {
                for z in [-half, half] {
                    out.push(Point3::new(0.45 + x, 0.0 + y, 0.2 + z));
                }
            }
        }
        out
    }

    /// A ray-traced sphere of radius `r` at `centre` on a grey background (depth in mm,
    /// as Z16), with the pixels left of column `hidden_left_of` painted over by something
    /// grey 10 cm in front, and every `flying`-th rim pixel's depth thrown 40 mm back.
    fn sphere_frame(centre: Point3<f64>, r: f64, hidden_left_of: f64, flying: usize) -> RgbdFrame {
        use crate::frame::{FrameMeta, Intrinsics};
        let (w, h) = (160usize, 120usize);
        let k = Intrinsics::pinhole(300.0, 300.0, 79.5, 59.5);
        let (mut rgb, mut depth) = (vec![120u8; 3 * w * h], vec![900u16; w * h]);
        let mut rim = 0;
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let d = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                let (dd, dc) = (d.norm_squared(), d.dot(&centre.coords));
                let disc = dc * dc - dd * (centre.coords.norm_squared() - r * r);
                if (u as f64) < hidden_left_of {
                    depth[i] = ((centre.z - 0.1) * 1e3).round() as u16;
                    continue;
                }
                if disc <= 0.0 {
                    continue;
                }
                let z = (dc - disc.sqrt()) / dd;
                rgb[3 * i..3 * i + 3].copy_from_slice(&[40, 200, 60]);
                depth[i] = (z * 1e3).round() as u16;
                // The rim: the outer tenth of the disc's radius, where disc < (1 − 0.9²)·|d|²r².
                if disc < 0.19 * dd * r * r && flying > 0 {
                    rim += 1;
                    if rim % flying == 0 {
                        depth[i] += 40;
                    }
                }
            }
        }
        let meta = FrameMeta { seq: 0, timestamp_ns: 0, device_timestamp_ns: None, width: w as u32, height: h as u32, intrinsics: k, depth_scale_m: 0.001 };
        RgbdFrame::new(meta, rgb, depth).unwrap()
    }

    #[test]
    fn the_marker_is_found_half_hidden_and_with_flying_pixels_at_its_rim() {
        let centre = Point3::new(0.02, -0.01, 0.5);
        let column = 300.0 * centre.x / centre.z + 79.5;
        for (hidden_left_of, flying, what) in [(0.0, 0, "in full"), (column, 0, "half hidden"), (0.0, 3, "with flying pixels"), (column - 3.0, 4, "both")] {
            let frame = sphere_frame(centre, 0.015, hidden_left_of, flying);
            let found = locate_marker(&frame, &HsvRange::SIM_MARKER, 20, 0.015).unwrap();
            let off = (found - centre).norm();
            assert!(off < 5e-4, "{what}: {:.2} mm off", 1e3 * off);
        }
        // The centroid at the median depth alone (a radius of 0 skips the fit) is pulled
        // off by the hidden half: what the sphere fit is for.
        let half = sphere_frame(centre, 0.015, column, 0);
        let surface = locate_marker(&half, &HsvRange::SIM_MARKER, 20, 0.0).unwrap();
        assert!((surface.x - centre.x).abs() > 0.003, "{surface}");
    }

    #[test]
    fn exact_pairs_give_back_the_pose_with_no_residual() {
        let camera_from_base = truth().inverse();
        let pairs: Vec<_> = cube(0.05).into_iter().map(|b| (b, camera_from_base * b)).collect();
        let fit = solve_hand_eye(&pairs).unwrap();
        assert!((fit.base_from_camera.translation.vector - truth().translation.vector).norm() < 1e-9);
        assert!(fit.base_from_camera.rotation.angle_to(&truth().rotation) < 1e-9);
        assert!(fit.rms_m < 1e-9);
    }

    #[test]
    fn a_bad_pair_shows_in_its_residual() {
        let camera_from_base = truth().inverse();
        let mut pairs: Vec<_> = cube(0.05).into_iter().map(|b| (b, camera_from_base * b)).collect();
        pairs[3].1.x += 0.02;
        let fit = solve_hand_eye(&pairs).unwrap();
        let worst = fit.residuals_m.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap().0;
        assert_eq!(worst, 3);
        assert!(fit.rms_m > 0.003, "{}", fit.rms_m);
    }

    #[test]
    fn too_few_flat_or_non_finite_poses_are_refused() {
        let camera_from_base = truth().inverse();
        let flat: Vec<_> = cube(0.05).into_iter().filter(|b| b.z > 0.2).map(|b| (b, camera_from_base * b)).collect();
        assert_eq!(flat.len(), 4);
        let err = solve_hand_eye(&flat).unwrap_err();
        assert!(err.to_string().contains("do not span 3D"), "{err}");
        assert!(solve_hand_eye(&flat[..3]).unwrap_err().to_string().contains("at least 4"));
        let mut nan: Vec<_> = cube(0.05).into_iter().map(|b| (b, camera_from_base * b)).collect();
        nan[0].1.y = f64::NAN;
        assert!(solve_hand_eye(&nan).unwrap_err().to_string().contains("non-finite"));
    }
}
