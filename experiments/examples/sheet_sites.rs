//! The camera edge's sheet sites against the sim's sheet, site by site, over the babbling
//! the experiments train on (seed 7, clear view): for each site, how often the gripper hid
//! it, its mean distance from the true sheet at the site, and its noise (the distance
//! between two extractions of the same state under independent depth noise, ÷ √2).
//!
//! `sheet_sites [FRAMES]` (300 by default). The true sheet at a site (x', y') of the
//! sheet's frame is the height there of a plane fitted, with the camera edge's weights, to
//! the sim's sheet sampled on a 64 × 64 grid within 1 cm of it.

use anyhow::Context;
use nalgebra::{Matrix3, Point3, Vector3};
use shapeservo_experiments::{ExperimentScenario, Method, Object};

/// The sim's sheet sampled this finely for the truth (64 × 64, 4.4 mm apart on the
/// default 28 cm sheet).
const TRUTH_POINTS: usize = 4096;
/// The truth's plane takes the sim's points within this of the site, m.
const TRUTH_RADIUS_M: f64 = 0.01;

fn main() -> anyhow::Result<()> {
    let frames: usize = std::env::args().nth(1).map(|a| a.parse().context("FRAMES")).transpose()?.unwrap_or(300);
    let scenario = ExperimentScenario::paper(Object::Sheet, Method::Cm3);
    let sim = scenario.sim_scenario()?;
    let spec = shapeservo_experiments::setup::servo_spec(Object::Sheet, &sim)?;
    let sheet = spec.params().surface_frame.context("the sheet's spec has no frame")?;
    let config = shapeservo_experiments::setup::camera_config(Object::Sheet, &sim)?;
    let shapeservo_edge_camera::ShapeSpec::Surface { rows, cols } = config.extraction.shape else {
        anyhow::bail!("the sheet is not extracted as a surface");
    };
    let sites = sheet.sites(rows, cols);
    let mut twin = shapeservo_experiments::fill::Twin::new(&scenario, &sim)?;
    let n = sites.len();
    let (mut hidden, mut error, mut height, mut noise, mut twins) = (vec![0usize; n], vec![0.0; n], vec![0.0; n], vec![0.0; n], 0usize);
    // Frames in which the sim's sheet reached the site.
    let mut truths = vec![0usize; n];
    let mut seen = 0usize;
    shapeservo_experiments::fill::camera_babbling_observed(&scenario, &sim, frames, 7, &mut |world, seq, o| {
        let truth: Vec<Point3<f64>> = world.object_points_camera(TRUTH_POINTS)?.iter().map(|p| sheet.to_local(p)).collect();
        for (i, site) in sites.iter().enumerate() {
            hidden[i] += usize::from(!o.visible[i]);
            let Some(z) = plane_height(&truth, site.x, site.y) else { continue };
            truths[i] += 1;
            let p = sheet.to_local(&Point3::from(o.points[i]));
            error[i] += (sheet.to_camera(&Point3::new(site.x, site.y, z)) - Point3::from(o.points[i])).norm();
            height[i] += p.z - z;
        }
        seen += 1;
        if let Some(again) = twin.extract(world, seq)? {
            for (i, (a, b)) in o.points.iter().zip(&again.points).enumerate() {
                noise[i] += (Point3::from(*a) - Point3::from(*b)).norm() / std::f64::consts::SQRT_2;
            }
            twins += 1;
        }
        Ok(())
    })?;
    anyhow::ensure!(seen > 0 && twins > 0, "no frame was seen in full");
    let mm = |v: f64, count: usize| 1e3 * v / count as f64;
    // Per site over the frames the sim's sheet reached it.
    for i in 0..n {
        let t = truths[i].max(1) as f64;
        error[i] /= t;
        height[i] /= t;
    }
    println!("site | gripper hid it | error mm | height bias mm | noise mm | frames with a truth");
    println!("---|---|---|---|---|---");
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| error[b].total_cmp(&error[a]));
    for &i in &order {
        println!("{i} | {:.0} % | {:.2} | {:+.2} | {:.2} | {}", 100.0 * hidden[i] as f64 / seen as f64, 1e3 * error[i], 1e3 * height[i], mm(noise[i], twins), truths[i]);
    }
    let mean = |v: &[f64]| 1e3 * v.iter().sum::<f64>() / n as f64;
    println!("mean | | {:.3} | {:+.3} | {:.3} |", mean(&error), mean(&height), mean(&noise) / twins as f64);
    println!("({seen} frames seen in full, {twins} of them twice)");
    Ok(())
}

/// z' at (x, y) of the plane fitted to `cloud` within [`TRUTH_RADIUS_M`], with weights
/// (1 − (d/ρ)²)².
fn plane_height(cloud: &[Point3<f64>], x: f64, y: f64) -> Option<f64> {
    let r2 = TRUTH_RADIUS_M * TRUTH_RADIUS_M;
    let (mut ata, mut atb, mut count) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros(), 0usize);
    for p in cloud {
        let (dx, dy) = (p.x - x, p.y - y);
        let d2 = dx * dx + dy * dy;
        if d2 < r2 {
            let a = Vector3::new(1.0, dx, dy);
            let w = (1.0 - d2 / r2).powi(2);
            ata += a * a.transpose() * w;
            atb += a * (p.z * w);
            count += 1;
        }
    }
    // Fewer than 6 points, or ones on a line (the sheet drawn back to the site's edge):
    // no truth there.
    if count < 6 {
        return None;
    }
    let ridge = ata[(0, 0)] * (0.05 * TRUTH_RADIUS_M).powi(2);
    ata[(1, 1)] += ridge;
    ata[(2, 2)] += ridge;
    ata.cholesky().map(|c| c.solve(&atb)[0]).filter(|z| z.is_finite())
}
