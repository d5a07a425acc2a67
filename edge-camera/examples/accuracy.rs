//! Extraction accuracy against the simulator's ground truth, per object kind,
//! over a few hundred noisy frames of a moving object:
//!
//! - clear: extraction alone, no occluder;
//! - occluded + perfect prior: a cardboard hides part of the object and the
//!   prior offered for each frame is the true shape;
//! - occluded + hold prior: the same occluder, no predictions, so each frame
//!   is filled from the last fused shape.
//!
//! Both occluded cases run twice: with this crate's `NearestPointRegistrar`
//! and with the shape crate's `register_to_prior` (`ShapeRegistrar`).
//!
//! The point error is each point's distance to the true shape (a dense sample
//! of the object). The order check counts frames whose ordering disagrees with
//! the first clear frame's against the ground truth (cable: which end comes
//! first; loop: direction), or is no clean order at all (more than a tenth of
//! the steps between neighbouring points go backwards along the truth).
//!
//! `cargo run --release -p shapeservo-edge-camera --example accuracy [-- FRAMES]`

use anyhow::{Context, Result, bail};
use nalgebra::{Point3, Vector3};
use shapeservo_edge_camera::{
    Extraction, ExtractionConfig, Extractor, FilledFrom, FrameSource, FusedShape, Fusion, FusionConfig, FusionOutcome, HsvRange,
    NearestPointRegistrar, Prediction, Registrar, ShapeRegistrar, ShapeSpec, SimSource,
};
use shapeservo_shape::{Alignment, RegistrationParams};
use shapeservo_sim::{ObjectKind, OccluderState, Scenario};


#[derive(Default)]
struct Stats {
    sum: f64,
    count: usize,
    max: f64,
    frames: usize,
    unusable: usize,
    order_flips: usize,
    hidden_fraction_sum: f64,
    filled: [usize; 3],
}

impl Stats {
    fn add_points(&mut self, points: &[Point3<f64>], dense_truth: &[Point3<f64>]) {
        for p in points {
            let d = dense_truth.iter().map(|q| (p - q).norm()).fold(f64::INFINITY, f64::min);
            self.sum += d;
            self.count += 1;
            self.max = self.max.max(d);
        }
        self.frames += 1;
    }

    fn row(&self, name: &str) -> String {
        let mean_mm = if self.count > 0 { 1e3 * self.sum / self.count as f64 } else { f64::NAN };
        let hidden = if self.frames + self.unusable > 0 { self.hidden_fraction_sum / (self.frames + self.unusable) as f64 } else { 0.0 };
        format!(
            "| {name:<28} | {:>6} | {:>8} | {:>9.2} | {:>8.2} | {:>6.0}% | {:>5} | {:>4}/{:>4}/{:>4} |",
            self.frames,
            self.unusable,
            mean_mm,
            1e3 * self.max,
            100.0 * hidden,
            self.order_flips,
            self.filled[0],
            self.filled[1],
            self.filled[2],
        )
    }
}

/// Orientation of an extracted curve against the truth: +1 same order, −1
/// reversed, 0 neither (more than a tenth of the steps between neighbours go
/// against the majority, as when a contour runs out along one side of the
/// object and back along the other).
fn orientation(points: &[Point3<f64>], truth: &[Point3<f64>], closed: bool) -> i32 {
    let nearest = |p: &Point3<f64>| {
        truth
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - p).norm().total_cmp(&(b.1 - p).norm()))
            .map_or(0, |(i, _)| i as i64)
    };
    let n = truth.len() as i64;
    let idx: Vec<i64> = points.iter().map(nearest).collect();
    let (mut forward, mut backward) = (0usize, 0usize);
    for w in idx.windows(2) {
        let mut d = w[1] - w[0];
        if closed {
            d = (d + n + n / 2) % n - n / 2;
        }
        match d.signum() {
            1 => forward += 1,
            -1 => backward += 1,
            _ => {}
        }
    }
    let steps = idx.len().saturating_sub(1);
    if 10 * forward.min(backward) > steps {
        0
    } else if forward >= backward {
        1
    } else {
        -1
    }
}

fn occluder_for(source: &SimSource, kind: ObjectKind) -> Result<OccluderState> {
    let world = source.world();
    let eye = source.camera().extrinsics().optical_center_world();
    let points = world.object_points(64)?;
    // Cover one side of the object: about 30 % of a curve, a strip of the sheet.
    let (at, size) = match kind {
        ObjectKind::Cable => (points[points.len() * 55 / 100], (0.075, 0.075)),
        ObjectKind::Loop => (points[points.len() / 2], (0.09, 0.12)),
        _ => (points[points.len() * 3 / 4], (0.04, 0.04)),
    };
    let center = at + (eye - at) * 0.4;
    Ok(OccluderState::facing(Point3::from(center.coords), &eye, size.0, size.1))
}

fn config(kind: ObjectKind) -> ExtractionConfig {
    let shape = match kind {
        ObjectKind::Cable => ShapeSpec::Centerline { num_points: 64 },
        ObjectKind::Loop => ShapeSpec::Contour { num_points: 64 },
        _ => ShapeSpec::Surface { rows: 4, cols: 8 },
    };
    // The sim's tube radii: the camera sees the tube's surface, the truth is its axis.
    let surface_offset_m = match kind {
        ObjectKind::Cable => 0.005,
        ObjectKind::Loop => 0.009,
        _ => 0.0,
    };
    ExtractionConfig { shape, object: HsvRange::SIM_OBJECT, marker: Some(HsvRange::SIM_MARKER), min_object_px: 150, surface_offset_m, ..ExtractionConfig::default() }
}

struct Ctx<'a> {
    seq: u64,
    timestamp_ns: u64,
    hidden: f64,
    kind: ObjectKind,
    closed: bool,
    reference: Option<i32>,
    truth: &'a [Point3<f64>],
    dense: &'a [Point3<f64>],
}

fn record<R: Registrar>(fusion: &mut Fusion<R>, st: &mut Stats, extraction: &Extraction, ctx: &Ctx<'_>) -> Result<()> {
    st.hidden_fraction_sum += ctx.hidden;
    match fusion.fuse(ctx.seq, ctx.timestamp_ns, extraction)? {
        FusionOutcome::Fused(f) => {
            st.filled[match f.filled_from {
                FilledFrom::None => 0,
                FilledFrom::Prediction { .. } => 1,
                FilledFrom::Hold => 2,
            }] += 1;
            let flipped = ctx.kind != ObjectKind::Sheet && {
                let o = orientation(&f.points, ctx.truth, ctx.closed);
                o == 0 || ctx.reference.is_some_and(|r| o != r)
            };
            if flipped {
                st.order_flips += 1;
                if std::env::var_os("ACCURACY_VERBOSE").is_some() {
                    let idx: Vec<String> = f
                        .points
                        .iter()
                        .zip(&f.visible)
                        .map(|(p, v)| {
                            let i = ctx.truth.iter().enumerate().min_by(|a, b| (a.1 - p).norm().total_cmp(&(b.1 - p).norm())).map_or(0, |(i, _)| i);
                            format!("{i}{}", if *v { "" } else { "*" })
                        })
                        .collect();
                    eprintln!("frame {}: fused order flipped ({:?}); nearest truth index per point (* unsupported): {}", ctx.seq, f.filled_from, idx.join(" "));
                }
            }
            st.add_points(&f.points, ctx.dense);
        }
        FusionOutcome::Unusable(_) => st.unusable += 1,
    }
    Ok(())
}

fn run(kind: ObjectKind, frames: u64) -> Result<[Stats; 5]> {
    let mut scenario = Scenario::default_for(kind);
    scenario.sample_points = config(kind).shape.num_points();
    let mut source = SimSource::new(&scenario, 0.1, Some(frames))?;
    // The clear pass has no occluder at all (the scenario's own schedule is off).
    source.set_occluder(Some(OccluderState::absent()));
    let n = scenario.sample_points;
    let closed = kind == ObjectKind::Loop;
    let mut ex = Extractor::new(config(kind))?;
    let fusion_config = FusionConfig { num_points: n, max_consecutive_holds: u32::MAX, ..FusionConfig::default() };
    let registrar = NearestPointRegistrar { match_radius_m: 0.015, ..NearestPointRegistrar::default() };
    let mut perfect = Fusion::new(fusion_config, registrar)?;
    let mut hold = Fusion::new(fusion_config, registrar)?;
    let shape_registrar = ShapeRegistrar {
        params: RegistrationParams { gate_m: 0.01, alignment: Alignment::Translation, ..RegistrationParams::default() },
    };
    let mut perfect_shape = Fusion::new(fusion_config, shape_registrar)?;
    let mut hold_shape = Fusion::new(fusion_config, shape_registrar)?;
    let mut stats: [Stats; 5] = Default::default();
    let verbose = std::env::var_os("ACCURACY_VERBOSE").is_some();
    let mut k = 0u64;
    // Orientation against the sim's order, fixed by the first clear frame.
    let mut reference: Option<i32> = None;
    while let Some(frame) = source.next_frame()? {
        // Smooth babbling within the paper's saturation |u_i| ≤ 0.01 m/s.
        let t = k as f64 * 0.1;
        source.set_velocity(0.01 * Vector3::new((0.31 * t).sin(), (0.17 * t + 1.0).sin(), (0.23 * t + 2.0).sin()));
        let truth = source.ground_truth().context("no ground truth")?;
        let dense: Vec<Point3<f64>> = {
            let iso = source.world().camera_from_world();
            source.world().object_points(if closed || kind == ObjectKind::Cable { 2000 } else { 2500 })?.iter().map(|p| iso * p).collect()
        };
        // Clear.
        match ex.extract(&frame)? {
            Extraction::Usable(s) => {
                if kind != ObjectKind::Sheet {
                    let o = orientation(&s.points, &truth.points_camera, closed);
                    if o == 0 || *reference.get_or_insert(o) != o {
                        stats[0].order_flips += 1;
                        if verbose {
                            eprintln!("{} frame {k}: order flipped, start {:?} {:?}", kind.name(), s.start, s.pixels[0]);
                        }
                    }
                }
                if verbose {
                    let errors: Vec<f64> = s.points.iter().map(|p| dense.iter().map(|q| (p - q).norm()).fold(f64::INFINITY, f64::min)).collect();
                    let (i, worst) = errors.iter().copied().enumerate().fold((0, 0.0), |a, (i, e)| if e > a.1 { (i, e) } else { a });
                    if worst > 0.02 {
                        eprintln!(
                            "{} frame {k}: clear max error {:.1} mm at point {i} (pixel {:?}, visible {}), {:?}",
                            kind.name(),
                            worst * 1e3,
                            s.pixels[i],
                            s.visible[i],
                            s.occlusion
                        );
                    }
                }
                stats[0].add_points(&s.points, &dense);
                // The first clear frame seeds the hold prior.
                if k == 0 {
                    let seed = FusedShape {
                        seq: frame.seq,
                        timestamp_ns: frame.timestamp_ns,
                        points: s.points.clone(),
                        visible: s.visible.clone(),
                        filled_from: FilledFrom::None,
                    };
                    hold.seed(seed.clone())?;
                    hold_shape.seed(seed)?;
                }
            }
            Extraction::Unusable(why) => {
                stats[0].unusable += 1;
                if verbose {
                    eprintln!("{} frame {k}: clear frame unusable: {why:?}", kind.name());
                }
            }
        }
        if k == 0 {
            k += 1;
            continue;
        }
        // Occluded: the same world state rendered with the cardboard.
        let (occluded, occluded_truth) = source.render_with(&occluder_for(&source, kind)?)?;
        let hidden = occluded_truth.visible.iter().filter(|v| !**v).count() as f64 / n as f64;
        let extraction = ex.extract(&occluded)?;
        // The perfect prior, in the extractor's order (the sim's order is the
        // same for the cable; reversed where the loop runs the other way).
        let mut prior = truth.points_camera.clone();
        if reference == Some(-1) {
            prior.reverse();
        }
        let offered = Prediction { model_id: "ground-truth".into(), seq: frame.seq, points: prior, received_at_ns: frame.timestamp_ns };
        perfect.offer_prediction(offered.clone())?;
        perfect_shape.offer_prediction(offered)?;
        let ctx = Ctx { seq: frame.seq, timestamp_ns: frame.timestamp_ns, hidden, kind, closed, reference, truth: &truth.points_camera, dense: &dense };
        record(&mut perfect, &mut stats[1], &extraction, &ctx)?;
        record(&mut hold, &mut stats[2], &extraction, &ctx)?;
        record(&mut perfect_shape, &mut stats[3], &extraction, &ctx)?;
        record(&mut hold_shape, &mut stats[4], &extraction, &ctx)?;
        k += 1;
    }
    Ok(stats)
}

fn main() -> Result<()> {
    let frames: u64 = match std::env::args().nth(1) {
        Some(a) => a.parse().context("FRAMES must be a number")?,
        None => 300,
    };
    if frames < 2 {
        bail!("need at least 2 frames");
    }
    println!("{frames} frames per object, sim depth noise on, 10 Hz, |u_i| <= 0.01 m/s");
    println!("| object, case                 | frames | unusable | mean (mm) | max (mm) | hidden | flips | none/pred/hold |");
    println!("|---|---|---|---|---|---|---|---|");
    for kind in [ObjectKind::Cable, ObjectKind::Loop, ObjectKind::Sheet] {
        let stats = run(kind, frames)?;
        let cases = [
            "clear",
            "occluded, perfect prior",
            "occluded, hold prior",
            "occluded, perfect, shape reg.",
            "occluded, hold, shape reg.",
        ];
        for (stat, case) in stats.iter().zip(cases) {
            println!("{}", stat.row(&format!("{} {case}", kind.name())));
        }
    }
    Ok(())
}
