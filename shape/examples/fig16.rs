//! Reproduces Fig. 16: fitting error and time per fit for centerlines, contours and
//! surfaces, every basis, LSM and MLS, over the paper's orders, on seeded analytic shapes
//! with noise, or on the `sim` crate's cable, loop and sheet under motor babbling
//! (`--source sim`). Writes DIR/fig16.md (tables and the paper's findings checked) and
//! DIR/fig16.png.
//!
//! cargo run --release -p shapeservo-shape --example fig16 -- --out DIR [--source analytic|sim] [--shapes K] [--noise-mm X] [--seed S] [--pca-m M]

use anyhow::{bail, Context, Result};
use plotters::prelude::*;
use shapeservo_shape::study::{markdown_table, run_study, StudyConfig, StudyRow};
use shapeservo_shape::{shapes, BasisKind, FitMethod, NormBox, ShapeKind};
use std::fmt::Write as _;
use std::path::PathBuf;

const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

#[derive(Clone, Copy, PartialEq, Eq)]
enum Source {
    Analytic,
    Sim,
}

struct Args {
    out: PathBuf,
    source: Source,
    shapes: usize,
    noise_m: f64,
    seed: u64,
    pca_m: usize,
}

fn parse_args() -> Result<Args> {
    let mut args = Args { out: PathBuf::new(), source: Source::Analytic, shapes: 200, noise_m: 0.0005, seed: 16, pca_m: 1 };
    let mut out = None;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = || it.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--out" => out = Some(PathBuf::from(value()?)),
            "--source" => {
                args.source = match value()?.as_str() {
                    "analytic" => Source::Analytic,
                    "sim" => Source::Sim,
                    other => bail!("--source is analytic or sim, not {other:?}"),
                }
            }
            "--shapes" => args.shapes = value()?.parse().context("--shapes")?,
            "--noise-mm" => args.noise_m = value()?.parse::<f64>().context("--noise-mm")? * 1e-3,
            "--seed" => args.seed = value()?.parse().context("--seed")?,
            "--pca-m" => args.pca_m = value()?.parse().context("--pca-m")?,
            "-h" | "--help" => {
                println!("fig16 --out DIR [--source analytic|sim (analytic)] [--shapes K (200)] [--noise-mm X (0.5)] [--seed S (16)] [--pca-m M (1)]");
                std::process::exit(0);
            }
            other => bail!("unknown argument {other:?} (try --help)"),
        }
    }
    args.out = out.context("--out DIR is required")?;
    if args.shapes == 0 {
        bail!("--shapes must be at least 1");
    }
    Ok(args)
}

fn main() -> Result<()> {
    let args = parse_args()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let (cables, contours, sheets, sheet_box, origin) = match args.source {
        Source::Analytic => (
            shapes::cables(args.shapes, 64, args.noise_m, args.seed)?,
            shapes::contours(args.shapes, 64, args.noise_m, args.seed + 1)?,
            shapes::sheets(args.shapes, 32, args.noise_m, args.seed + 2)?,
            shapes::SHEET_BOX,
            "seeded analytic shapes",
        ),
        Source::Sim => {
            let cables = sim_shapes(shapeservo_sim::ObjectKind::Cable, 64, &args, 0)?;
            let contours = sim_shapes(shapeservo_sim::ObjectKind::Loop, 64, &args, 1)?;
            let sheets = sim_shapes(shapeservo_sim::ObjectKind::Sheet, 32, &args, 2)?;
            let sheet_box = NormBox::around(sheets.iter().flatten(), 0.01).context("the sim's sheets span no area")?;
            (cables, contours, sheets, sheet_box, "the sim crate's default cable, loop and sheet under motor babbling (camera frame, every 5th tick)")
        }
    };
    let config = StudyConfig { pca_components: args.pca_m, surface_box: sheet_box, ..StudyConfig::default() };
    let rows = run_study(&config, &cables, &contours, &sheets)?;

    let mut md = String::new();
    writeln!(
        md,
        "Fig. 16 reproduction on {origin}: {} shapes per kind (cables N=64, contours N=64, sheets N=32), noise σ = {} mm, seed {}.\n\
         MLS d: centerline {}, contour {}, surface {} (box-normalised); after-PCA error and fit time use m = {} \
         with a PCA basis fitted on the first {} shapes.",
        args.shapes,
        args.noise_m * 1e3,
        args.seed,
        config.centerline_support_radius,
        config.contour_support_radius,
        config.surface_support_radius,
        config.pca_components,
        config.pca_calibration_shapes
    )?;
    md.push_str(&table3_section(&cables, &contours, &sheets, sheet_box)?);
    md.push_str("\n### Findings of §VII-C, checked\n\n");
    md.push_str(&findings(&rows, args.pca_m));
    md.push_str("\n### Table\n");
    md.push_str(&markdown_table(&rows));
    let md_path = args.out.join("fig16.md");
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;

    let png_path = args.out.join("fig16.png");
    plot(&rows, &png_path)?;
    println!("wrote {} and {}", md_path.display(), png_path.display());
    Ok(())
}

/// `count` shapes of the sim's default `kind` (N points, camera frame): a babbling run of
/// 5·count ticks, every 5th tick kept so that consecutive shapes differ, with Gaussian
/// noise of σ = `--noise-mm` on every coordinate.
fn sim_shapes(kind: shapeservo_sim::ObjectKind, n: usize, args: &Args, salt: u64) -> Result<Vec<Vec<nalgebra::Point3<f64>>>> {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let mut scenario = shapeservo_sim::Scenario::default_for(kind);
    scenario.sample_points = n;
    let samples = shapeservo_sim::babble(&scenario, 5 * args.shapes, args.seed + salt)
        .with_context(|| format!("babbling the sim's {kind:?}"))?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed + 100 + salt);
    let noise = rand_distr::Normal::new(0.0, args.noise_m).context("--noise-mm")?;
    Ok(samples
        .iter()
        .step_by(5)
        .map(|s| s.c_k.iter().map(|p| p + nalgebra::Vector3::from_fn(|_, _| noise.sample(&mut rng))).collect())
        .collect())
}

/// Error of the Table 3 specs themselves: before PCA (m = N), and after PCA with m = 1, 2, 4
/// (basis fitted on the first 20 shapes, error on the rest).
fn table3_section(
    cables: &[Vec<nalgebra::Point3<f64>>],
    contours: &[Vec<nalgebra::Point3<f64>>],
    sheets: &[Vec<nalgebra::Point3<f64>>],
    sheet_box: NormBox,
) -> Result<String> {
    use shapeservo_shape::{FeatureExtractor, FeatureSpec};
    let mut out = String::from("\n### Table 3 configurations\n\n| kind | spec | error mm, before PCA | m = 1 | m = 2 | m = 4 |\n|---|---|---|---|---|---|\n");
    let cases = [
        (ShapeKind::Centerline, FeatureSpec::table3(ShapeKind::Centerline), cables),
        (ShapeKind::Contour, FeatureSpec::table3(ShapeKind::Contour), contours),
        (ShapeKind::Surface, FeatureSpec::table3(ShapeKind::Surface).with_normalisation(sheet_box)?, sheets),
    ];
    for (kind, spec, set) in cases {
        let (calib, eval) = set.split_at(20.min(set.len() / 2));
        let mean = |spec: &FeatureSpec| -> Result<f64> {
            let mut ex = FeatureExtractor::new(spec)?;
            let mut sum = 0.0;
            for s in eval {
                sum += ex.fitting_error(s)?;
            }
            Ok(sum / eval.len() as f64 * 1e3)
        };
        let label = format!(
            "{} {} n={} d={:?}",
            spec.method().name(),
            spec.basis().name(),
            spec.order(),
            spec.support_radius()
        );
        let mut cells = Vec::new();
        if spec.method() == FitMethod::Mls {
            for m in [spec.num_points(), 1, 2, 4] {
                let mut p = spec.params().clone();
                p.pca_components = Some(m);
                let s = FeatureSpec::new(p)?.with_pca_from(calib)?;
                cells.push(format!("{:.3}", mean(&s)?));
            }
        } else {
            cells.push(format!("{:.3}", mean(&spec)?));
            cells.extend(["–".to_string(), "–".to_string(), "–".to_string()]);
        }
        writeln!(out, "| {} | {} | {} |", kind.name(), label, cells.join(" | "))?;
    }
    Ok(out)
}

fn rows_of(rows: &[StudyRow], kind: ShapeKind, method: FitMethod, basis: BasisKind) -> Vec<&StudyRow> {
    rows.iter().filter(|r| r.kind == kind && r.method == method && r.basis == basis).collect()
}

/// The three qualitative claims of §VII-C, counted on the rows.
fn findings(rows: &[StudyRow], pca_m: usize) -> String {
    let mut out = String::new();
    let kinds = [ShapeKind::Centerline, ShapeKind::Contour, ShapeKind::Surface];
    // 1. MLS beats LSM at the same order.
    for kind in kinds {
        let (mut wins, mut wins_pca, mut total) = (0, 0, 0);
        for r in rows.iter().filter(|r| r.kind == kind && r.method == FitMethod::Mls) {
            let lsm = rows.iter().find(|l| {
                l.kind == kind && l.method == FitMethod::Lsm && l.basis == r.basis && l.order == r.order
            });
            if let (Some(m), Some(Some(l))) = (r.mean_error_m, lsm.map(|l| l.mean_error_m)) {
                total += 1;
                wins += usize::from(m < l);
                wins_pca += usize::from(r.mean_error_pca_m.is_some_and(|p| p < l));
            }
        }
        let _ = writeln!(
            out,
            "- {}: MLS error < LSM error at the same basis and order in {wins}/{total} cases before PCA, {wins_pca}/{total} after PCA (m = {m}).",
            kind.name(),
            m = pca_m
        );
    }
    // 2. Error falls as the order grows.
    for kind in kinds {
        for method in [FitMethod::Lsm, FitMethod::Mls] {
            let (mut down, mut steps) = (0, 0);
            for basis in BasisKind::ALL {
                let rs = rows_of(rows, kind, method, basis);
                for w in rs.windows(2) {
                    if let (Some(a), Some(b)) = (w[0].mean_error_m, w[1].mean_error_m) {
                        steps += 1;
                        down += usize::from(b <= a * (1.0 + 1e-9));
                    }
                }
            }
            let _ = writeln!(
                out,
                "- {} {}: error does not grow from one order to the next in {down}/{steps} steps.",
                kind.name(),
                method.name()
            );
        }
    }
    // 3. Time ranking of the bases.
    for (label, pick) in [
        ("fit (precomputed)", (|r: &StudyRow| r.time_per_fit_s) as fn(&StudyRow) -> Option<f64>),
        ("setup (basis evaluation and factorisation)", |r: &StudyRow| r.time_per_setup_s),
        ("basis evaluation", |r: &StudyRow| Some(r.time_basis_eval_s)),
    ] {
        let mut mean: Vec<(BasisKind, f64)> = BasisKind::ALL
            .iter()
            .filter_map(|&b| {
                let ts: Vec<f64> = rows.iter().filter(|r| r.basis == b).filter_map(pick).collect();
                (!ts.is_empty()).then(|| (b, ts.iter().sum::<f64>() / ts.len() as f64))
            })
            .collect();
        mean.sort_by(|a, b| a.1.total_cmp(&b.1));
        let ranking: Vec<String> = mean.iter().map(|(b, t)| format!("{} {:.2} µs", b.name(), t * 1e6)).collect();
        let _ = writeln!(out, "- mean {label} time, fastest first: {}.", ranking.join(", "));
    }
    let failed: usize = rows.iter().filter(|r| r.failed > 0).count();
    let _ = writeln!(out, "- configurations with at least one FitError: {failed} of {}.", rows.len());
    out
}

fn colour(basis: BasisKind) -> RGBColor {
    match basis {
        BasisKind::Polynomial => RGBColor(31, 119, 180),
        BasisKind::Bernstein => RGBColor(255, 127, 14),
        BasisKind::CoxDeBoor => RGBColor(44, 160, 44),
        BasisKind::Trigonometric => RGBColor(214, 39, 40),
        BasisKind::TrigonometricPeriodic => RGBColor(148, 103, 189),
        BasisKind::Chebyshev => RGBColor(140, 86, 75),
        BasisKind::Legendre => RGBColor(127, 127, 127),
    }
}

fn plot(rows: &[StudyRow], path: &std::path::Path) -> Result<()> {
    let font = std::fs::read(FONT).with_context(|| {
        format!("the plot needs the DejaVu Sans font at {FONT} (Debian package fonts-dejavu-core)")
    })?;
    // plotters keeps registered fonts for the life of the process.
    let font: &'static [u8] = Box::leak(font.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, font)
        .map_err(|_| anyhow::anyhow!("{FONT} is not a usable font"))?;

    let root = BitMapBackend::new(path, (1500, 1500)).into_drawing_area();
    root.fill(&WHITE)?;
    let (title, body) = root.split_vertically(40);
    title.titled(
        "Fig. 16 reproduction: mean fitting error and time per fit (solid: LSM, dots: MLS before PCA)",
        ("sans-serif", 22),
    )?;
    let panels = body.split_evenly((3, 2));
    let kinds = [ShapeKind::Centerline, ShapeKind::Contour, ShapeKind::Surface];
    for (row_idx, kind) in kinds.iter().enumerate() {
        let of_kind: Vec<&StudyRow> = rows.iter().filter(|r| r.kind == *kind).collect();
        let orders: Vec<usize> = of_kind.iter().map(|r| r.order).collect();
        let (omin, omax) = (
            orders.iter().copied().min().unwrap_or(1) as f64,
            orders.iter().copied().max().unwrap_or(2) as f64,
        );
        for (col, metric) in ["error (mm)", "fit time (µs)"].iter().enumerate() {
            let value = |r: &StudyRow| -> Option<f64> {
                if col == 0 { r.mean_error_m.map(|e| e * 1e3) } else { r.time_per_fit_s.map(|t| t * 1e6) }
            };
            let vals: Vec<f64> = of_kind.iter().filter_map(|r| value(r)).filter(|v| *v > 0.0).collect();
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min).max(1e-6);
            let hi = vals.iter().copied().fold(0.0, f64::max).max(lo * 10.0);
            let area = &panels[row_idx * 2 + col];
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{}: {}", kind.name(), metric), ("sans-serif", 20))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(70)
                .build_cartesian_2d(omin..omax, (lo * 0.8..hi * 1.25).log_scale())?;
            chart
                .configure_mesh()
                .x_desc(if *kind == ShapeKind::Surface { "n_x = n_y" } else { "n" })
                .y_desc(*metric)
                .x_labels((omax - omin) as usize + 1)
                .x_label_formatter(&|x| format!("{x:.0}"))
                .y_label_formatter(&|y| format!("{y:.3}"))
                .light_line_style(WHITE)
                .label_style(("sans-serif", 14))
                .draw()?;
            for basis in BasisKind::ALL {
                let c = colour(basis);
                for method in [FitMethod::Lsm, FitMethod::Mls] {
                    let pts: Vec<(f64, f64)> = rows_of(rows, *kind, method, basis)
                        .iter()
                        .filter_map(|r| value(r).filter(|v| *v > 0.0).map(|v| (r.order as f64, v)))
                        .collect();
                    let series = chart.draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))?;
                    if method == FitMethod::Lsm && row_idx == 0 && col == 0 {
                        series.label(basis.name()).legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(3))
                        });
                    }
                    if method == FitMethod::Mls {
                        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
                    }
                }
            }
            if row_idx == 0 && col == 0 {
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 14))
                    .position(SeriesLabelPosition::LowerLeft)
                    .draw()?;
            }
        }
    }
    root.present().with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
