//! `--all`: every experiment of §VII on the sim, its figures, and a report that checks the
//! paper's qualitative findings claim by claim. Also the robustness sweep.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use shapeservo_gpu_predictor::{Arch, EvalReport, LinearJacobian, Predictor};
use shapeservo_shape::study::{StudyConfig, StudyRow, markdown_table, run_study};
use shapeservo_shape::{FitMethod, NormBox, ShapeKind};

use crate::fill::{Filler, TrainingPlan, prepare};
use crate::jacobian::{JacobianStudy, study};
use crate::metrics::TracePoint;
use crate::run::{RunResult, run};
use crate::scenario::{ExperimentScenario, Fill, Method, Object};

/// Settings shared by every command.
#[derive(Debug, Clone)]
pub struct Options {
    pub out_dir: PathBuf,
    /// Trained SPNs are kept here (and reused by later runs).
    pub models_dir: PathBuf,
    /// Epochs of one SPN's training.
    pub train_epochs: usize,
    /// And a wall-time bound on it, s (none: the epochs alone decide).
    pub train_seconds: Option<f64>,
    /// Steps of the SPN's training loss (gpu-predictor's `TrainOptions::rollout_steps`).
    pub train_rollout_steps: usize,
    /// The network an SPN is trained as.
    pub train_arch: Arch,
    pub progress: bool,
    /// The seeds every experiment of `--all` runs with (each moves the occluder and the
    /// depth noise differently).
    pub seeds: Vec<u64>,
    /// Runs of `--all` at once, each on its own thread.
    pub jobs: usize,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("runs/experiments"),
            models_dir: PathBuf::from("runs/models"),
            train_epochs: crate::fill::TRAINING_EPOCHS,
            train_seconds: None,
            train_rollout_steps: crate::fill::ROLLOUT_STEPS,
            train_arch: crate::fill::DEFAULT_ARCH,
            progress: false,
            seeds: (1..=5).collect(),
            jobs: 2,
        }
    }
}

impl Options {
    /// How SPNs are trained under these options.
    pub fn plan(&self) -> TrainingPlan {
        TrainingPlan {
            cache_dir: self.models_dir.clone(),
            epochs: self.train_epochs,
            seconds: self.train_seconds,
            rollout_steps: self.train_rollout_steps,
            arch: self.train_arch,
            progress: self.progress,
        }
    }
}

fn create_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))
}

fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(value)?).with_context(|| format!("cannot write {}", path.display()))
}

/// Runs one scenario and writes `<out>/<name>/{planner.jsonl, metrics.json, result.json,
/// fig64.png}`.
pub fn run_scenario(scenario: &ExperimentScenario, options: &Options) -> anyhow::Result<RunResult> {
    let filler = prepare(scenario, &scenario.sim_scenario()?, &options.plan())?;
    run_with(scenario, &filler, options)
}

/// [`run_scenario`] with a filler already prepared (shared by the runs of one object).
fn run_with(scenario: &ExperimentScenario, filler: &Filler, options: &Options) -> anyhow::Result<RunResult> {
    let dir = options.out_dir.join(&scenario.name);
    create_dir(&dir)?;
    let result = run(scenario, filler, Some(&dir.join("planner.jsonl")))?;
    write_outputs(&dir, &result)?;
    Ok(result)
}

fn write_outputs(dir: &Path, result: &RunResult) -> anyhow::Result<()> {
    write_json(&dir.join("metrics.json"), &result.metrics)?;
    write_json(&dir.join("result.json"), result)?;
    let title = format!(
        "{}: {} {} (fill: {})",
        result.scenario.object.experiment(),
        result.scenario.method.label(),
        result.scenario.method.description(),
        result.scenario.fill.name()
    );
    crate::plot::fig64(&title, &[result], &dir.join("fig64.png"))
}

/// One row of the metrics table.
pub fn metrics_row(r: &RunResult) -> String {
    let m = &r.metrics;
    let opt = |v: Option<u64>| v.map_or("–".into(), |v| v.to_string());
    format!(
        "| {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.2e} | {:.2e} | {} | {} | {:.1} | {} | {} | {} | {} |",
        r.scenario.object.experiment(),
        r.scenario.method.label(),
        r.scenario.seed,
        if m.converged {
            "yes"
        } else if r.aborted.is_some() {
            "no (the world failed)"
        } else {
            "no"
        },
        if m.waited_for_view > 0 { format!("{} (+{} waited)", m.t_max, m.waited_for_view) } else { m.t_max.to_string() },
        opt(m.t_d),
        opt(m.t_s),
        m.d_eff_m * 1e3,
        m.initial_error,
        m.final_error,
        m.q3_mean.map_or("–".into(), |v| format!("{v:.2e}")),
        m.workspace_violations,
        m.max_workspace_excess_m * 1e3,
        m.occluded_ticks,
        m.fill_error_mean_m.map_or("–".into(), |v| format!("{:.2}", v * 1e3)),
        m.occluded_error_gap.map_or("–".into(), |v| format!("{:.1} %", v * 100.0)),
        m.exit_jump.map_or("–".into(), |v| format!("{:.1} %", v * 100.0)),
    )
}

const METRICS_HEADER: &str = "| experiment | method | seed | converged | T_max | t_d | t_s | d_eff mm | ‖s*−s_0‖ | final ‖s*−s‖ (clear view) | Q3 mean | workspace violations | max excess mm | occluded ticks | fill error mm | occluded gap | exit jump |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n";

const SEEDS_HEADER: &str = "| experiment | method | converged | final ‖s*−s‖ / threshold | T_max | t_d | t_s | d_eff mm | workspace violations (ticks) | world failed | RTM updates at the iteration bound |\n|---|---|---|---|---|---|---|---|---|---|---|\n";

/// One row of the seeds table: `runs` are one experiment's runs of one method.
fn seeds_row(runs: &[&RunResult]) -> String {
    let converged: Vec<&&RunResult> = runs.iter().filter(|r| r.metrics.converged).collect();
    let of = |f: fn(&RunResult) -> Option<f64>| converged.iter().filter_map(|r| f(r)).collect::<Vec<_>>();
    let ratio: Vec<f64> = runs.iter().map(|r| r.metrics.final_error / r.metrics.threshold).collect();
    let (updates, hits) = runs.iter().fold((0, 0), |(u, h), r| (u + r.estimator_updates, h + r.estimator_limit_hits));
    format!(
        "| {} | {} | {} of {} | {} | {} | {} | {} | {} | {} | {} | {} |",
        runs[0].scenario.object.experiment(),
        runs[0].scenario.method.label(),
        converged.len(),
        runs.len(),
        fmt_mean_sd(&ratio, 2),
        fmt_mean_sd(&of(|r| Some(r.metrics.t_max as f64)), 0),
        fmt_mean_sd(&of(|r| r.metrics.t_d.map(|v| v as f64)), 0),
        fmt_mean_sd(&of(|r| r.metrics.t_s.map(|v| v as f64)), 0),
        fmt_mean_sd(&of(|r| Some(r.metrics.d_eff_m * 1e3)), 1),
        runs.iter().map(|r| r.metrics.workspace_violations).sum::<u64>(),
        runs.iter().filter(|r| r.aborted.is_some()).count(),
        if updates == 0 { "–".into() } else { format!("{hits} of {updates}") },
    )
}

/// The bar for the servo runs: CM2, CM3 and CM4 converge on every experiment in at
/// least 4 of 5 seeds (the same share of other seed counts) with the final clear-view error
/// under the threshold.
fn convergence_goal(runs: &[RunResult]) -> String {
    let mut lines = Vec::new();
    let mut met = true;
    for object in Object::ALL {
        for method in [Method::Cm2, Method::Cm3, Method::Cm4] {
            let of: Vec<&RunResult> = runs.iter().filter(|r| r.scenario.object == object && r.scenario.method == method).collect();
            if of.is_empty() {
                continue;
            }
            let ok = of.iter().filter(|r| r.metrics.converged && r.metrics.final_error < r.metrics.threshold).count();
            let enough = 5 * ok >= 4 * of.len();
            met &= enough;
            if !enough {
                lines.push(format!("{} {} in {ok} of {}", object.experiment(), method.label(), of.len()));
            }
        }
    }
    if met {
        "Every experiment's CM2, CM3 and CM4 converged with the final clear-view error under the threshold in at least \
         4 of 5 seeds."
            .into()
    } else {
        format!(
            "Below the bar of 4 in 5 seeds converged with the final clear-view error under the threshold: {}.",
            lines.join("; ")
        )
    }
}

/// The mean true error of a run over `len` ticks, its last value held after it stops:
/// a run that converges early keeps its final error.
fn error_area(r: &RunResult, len: usize) -> f64 {
    let last = r.trace.last().map_or(r.metrics.initial_error, |t| t.true_error);
    (0..len).map(|k| r.trace.get(k).map_or(last, |t| t.true_error)).sum::<f64>() / len.max(1) as f64
}

/// A finding of the paper and whether it holds here.
#[derive(Debug, Clone, Serialize)]
pub struct Claim {
    pub claim: String,
    pub holds: bool,
    pub evidence: String,
}

/// Mean and sample standard deviation (0 for one value; NaN for none).
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let sd = if v.len() > 1 { (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt() } else { 0.0 };
    (mean, sd)
}

/// "mean ± sd" of `v` as `show` writes the pair, or "–" for no values.
fn show_mean_sd(v: &[f64], show: impl Fn(f64, f64) -> String) -> String {
    if v.is_empty() {
        return "–".into();
    }
    let (m, s) = mean_sd(v);
    show(m, s)
}

fn fmt_mean_sd(v: &[f64], digits: usize) -> String {
    show_mean_sd(v, |m, s| format!("{m:.digits$} ± {s:.digits$}"))
}

/// The seeds the runs hold, in order.
fn seeds_of(runs: &[RunResult]) -> Vec<u64> {
    let mut seeds: Vec<u64> = runs.iter().map(|r| r.scenario.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    seeds
}

fn claim_cm3_best(runs: &[RunResult]) -> Claim {
    let mut evidence = String::new();
    let mut held = 0;
    let mut total = 0;
    let seeds = seeds_of(runs);
    for object in Object::ALL {
        let mut wins = 0;
        let mut scored = 0;
        let mut areas: Vec<(Method, Vec<f64>)> = Vec::new();
        for &seed in &seeds {
            let of: Vec<&RunResult> = runs.iter().filter(|r| r.scenario.object == object && r.scenario.seed == seed).collect();
            if of.len() < 2 {
                continue;
            }
            scored += 1;
            let len = of.iter().map(|r| r.trace.len()).max().unwrap_or(1);
            let scores: Vec<(Method, f64)> = of.iter().map(|r| (r.scenario.method, error_area(r, len))).collect();
            for (m, v) in &scores {
                match areas.iter_mut().find(|(am, _)| am == m) {
                    Some((_, vs)) => vs.push(*v),
                    None => areas.push((*m, vec![*v])),
                }
            }
            wins += usize::from(scores.iter().copied().min_by(|a, b| a.1.total_cmp(&b.1)).is_some_and(|b| b.0 == Method::Cm3));
        }
        if scored == 0 {
            continue;
        }
        total += 1;
        let ok = 2 * wins > scored;
        held += usize::from(ok);
        let _ = write!(
            evidence,
            "{}: CM3 lowest in {wins} of {scored} seeds; mean true error {}. ",
            object.experiment(),
            areas.iter().map(|(m, v)| format!("{} {}", m.label(), fmt_sci_mean_sd(v))).collect::<Vec<_>>().join(", "),
        );
    }
    Claim {
        claim: "CM3 (RTM + MPC h=5) minimises the error best (§VII-F)".into(),
        holds: total > 0 && held == total,
        evidence: format!(
            "rule: per seed, the method with the lowest mean true error over the longest run of that seed (a run that \
             stops keeps its last error) wins; the claim holds where CM3 wins in more than half of the seeds, in every \
             experiment. Holds in {held} of {total} experiments. {evidence}"
        ),
    }
}

fn fmt_sci_mean_sd(v: &[f64]) -> String {
    show_mean_sd(v, |m, s| format!("{m:.2e} ± {s:.1e}"))
}

fn claim_workspace(runs: &[RunResult]) -> Claim {
    let line = |ms: &[Method]| -> (u64, String) {
        let mut sum = 0;
        let mut parts = Vec::new();
        for object in Object::ALL {
            for &m in ms {
                let of: Vec<&RunResult> = runs.iter().filter(|r| r.scenario.object == object && r.scenario.method == m).collect();
                if of.is_empty() {
                    continue;
                }
                let ticks: u64 = of.iter().map(|r| r.metrics.workspace_violations).sum();
                let outside = of.iter().filter(|r| r.metrics.workspace_violations > 0).count();
                let excess = of.iter().map(|r| r.metrics.max_workspace_excess_m).fold(0.0, f64::max);
                sum += ticks;
                parts.push(format!(
                    "{} {} {ticks} ticks in {outside} of {} runs (up to {:.1} mm)",
                    object.name(),
                    m.label(),
                    of.len(),
                    excess * 1e3
                ));
            }
        }
        (sum, parts.join(", "))
    };
    let (inside, inside_text) = line(&[Method::Cm3, Method::Cm4]);
    let (outside, outside_text) = line(&[Method::Cm1, Method::Cm2]);
    Claim {
        claim: "CM3/CM4 stay inside the workspace, where CM1/CM2 may violate it (§VII-F)".into(),
        holds: inside == 0,
        evidence: format!(
            "rule: no CM3 or CM4 run of any seed has a tick outside the task box. CM3/CM4 ticks outside the task box, \
             over {} seeds: {inside} ({inside_text}). CM1/CM2: {outside} ({outside_text}). {}",
            seeds_of(runs).len(),
            if outside == 0 { "CM1/CM2 never left it either in these tasks, so the second half is not shown here." } else { "" }
        ),
    }
}

/// Fig. 23's claims, scored over the babbling seeds of `studies` (one study per object and
/// seed): §VII-D's "RTM η = 20 has the lowest T1" and "RTM avoids ill-conditioned Ĵ", the
/// latter as "an RTM has the lowest mean Q3", with §VII-F's "RTM η = 10 has the smallest Q3".
fn claims_rtm(studies: &[(u64, JacobianStudy)]) -> Vec<Claim> {
    let cells = studies.len();
    let mut t1_wins = 0;
    let mut q3_rtm = 0;
    let mut q3_eta10 = 0;
    let mut evidence = String::new();
    for object in Object::ALL {
        let of: Vec<&JacobianStudy> = studies.iter().filter(|(_, s)| s.object == object).map(|(_, s)| s).collect();
        if of.is_empty() {
            continue;
        }
        let mut line = Vec::new();
        for name in of[0].curves.iter().map(|c| c.name.as_str()) {
            let values = |f: fn(&crate::jacobian::EstimatorCurves) -> f64| -> Vec<f64> {
                of.iter().filter_map(|s| s.curves.iter().find(|c| c.name == name).map(f)).collect()
            };
            line.push(format!("{name} T1 {} Q3 {}", fmt_sci_mean_sd(&values(|c| c.t1_mean)), fmt_sci_mean_sd(&values(|c| c.q3_mean))));
        }
        for st in &of {
            let best_by = |f: fn(&crate::jacobian::EstimatorCurves) -> f64| {
                st.curves.iter().min_by(|a, b| f(a).total_cmp(&f(b))).map(|c| c.name.clone()).unwrap_or_default()
            };
            t1_wins += usize::from(best_by(|c| c.t1_mean) == "RTM η=20");
            let q3 = best_by(|c| c.q3_mean);
            q3_rtm += usize::from(q3.starts_with("RTM"));
            q3_eta10 += usize::from(q3.starts_with("RTM η=10"));
        }
        let _ = write!(evidence, "{} ({} seeds): {}. ", object.name(), of.len(), line.join("; "));
    }
    let rule = "rule: per object and babbling seed, the estimator with the lowest mean over the scored steps wins; the \
                claim holds where it wins in more than half of the (object, seed) cells";
    vec![
        Claim {
            claim: "RTM η = 20 has the lowest T1 (§VII-D)".into(),
            holds: cells > 0 && 2 * t1_wins > cells,
            evidence: format!("{rule}. RTM η=20 wins in {t1_wins} of {cells}. {evidence}"),
        },
        Claim {
            claim: "RTM avoids ill-conditioned Ĵ: an RTM has the lowest Q3 (§VII-D), RTM η = 10 the smallest (§VII-F)".into(),
            holds: cells > 0 && 2 * q3_rtm > cells && 2 * q3_eta10 > cells,
            evidence: format!(
                "{rule}. An RTM variant wins in {q3_rtm} of {cells}, an η = 10 one (normalised or literal eq. (48)) in \
                 {q3_eta10} of {cells}. Means ± sd over the seeds above."
            ),
        },
    ]
}

/// §VII-B/C: MLS fits better than LSM, raw and on the features used (after PCA), and the
/// trigonometric basis is the fastest of eqs. (3)–(6), Cox–de Boor the slowest.
fn claims_fitting(rows: &[StudyRow]) -> Vec<Claim> {
    let contour: Vec<&StudyRow> = rows.iter().filter(|r| r.kind == ShapeKind::Contour).collect();
    let (mut pairs, mut before, mut after) = (0, 0, 0);
    for lsm in contour.iter().filter(|r| r.method == FitMethod::Lsm) {
        let Some(mls) = contour.iter().find(|r| r.method == FitMethod::Mls && r.basis == lsm.basis && r.order == lsm.order) else {
            continue;
        };
        let (Some(l), Some(m)) = (lsm.mean_error_m, mls.mean_error_m) else { continue };
        pairs += 1;
        before += usize::from(m < l);
        after += usize::from(mls.mean_error_pca_m.is_some_and(|p| p < l));
    }
    let mls = Claim {
        claim: "MLS fits contours better than LSM, raw and after PCA (§VII-C)".into(),
        holds: pairs > 0 && before * 2 > pairs && after * 2 > pairs,
        evidence: format!(
            "rule: over the (basis, order) pairs of Fig. 16 on the sim's loop, MLS has the lower mean error in more than \
             half, both before and after PCA to one column. Before PCA in {before} of {pairs}; after PCA in {after} of {pairs}."
        ),
    };
    let paper = shapeservo_shape::BasisKind::PAPER;
    let times: Vec<(shapeservo_shape::BasisKind, f64)> = paper
        .iter()
        .filter_map(|b| {
            let t: Vec<f64> = rows.iter().filter(|r| r.basis == *b && r.method == FitMethod::Lsm).filter_map(|r| r.time_per_fit_s).collect();
            (!t.is_empty()).then(|| (*b, t.iter().sum::<f64>() / t.len() as f64))
        })
        .collect();
    let fastest = times.iter().min_by(|a, b| a.1.total_cmp(&b.1)).map(|t| t.0);
    let slowest = times.iter().max_by(|a, b| a.1.total_cmp(&b.1)).map(|t| t.0);
    let speed = Claim {
        claim: "The trigonometric basis is the fastest, Cox–de Boor the slowest (§VII-C)".into(),
        holds: fastest == Some(shapeservo_shape::BasisKind::Trigonometric) && slowest == Some(shapeservo_shape::BasisKind::CoxDeBoor),
        evidence: format!(
            "rule: mean LSM fit time per basis of eqs. (3)–(6) over every order and shape kind of Fig. 16 (wall time on \
             this machine, so it moves with its load). {}.",
            times.iter().map(|(b, t)| format!("{} {:.2} µs", b.name(), t * 1e6)).collect::<Vec<_>>().join(", ")
        ),
    };
    vec![mls, speed]
}

/// Fig. 61: RTM + MPC (CM3 or CM4) is best in T_max, t_d, t_s and d_eff.
fn claim_fig61(runs: &[RunResult]) -> Claim {
    type Metric = (&'static str, fn(&RunResult) -> Option<f64>);
    let metrics: [Metric; 4] = [
        ("T_max", |r| Some(r.metrics.t_max as f64)),
        ("t_d", |r| r.metrics.t_d.map(|v| v as f64)),
        ("t_s", |r| r.metrics.t_s.map(|v| v as f64)),
        ("d_eff", |r| Some(r.metrics.d_eff_m)),
    ];
    let seeds = seeds_of(runs);
    let mut parts = Vec::new();
    let mut all = true;
    for (name, f) in metrics {
        let (mut wins, mut cells) = (0, 0);
        for object in Object::ALL {
            for &seed in &seeds {
                let scored: Vec<(Method, f64)> = runs
                    .iter()
                    .filter(|r| r.scenario.object == object && r.scenario.seed == seed && r.metrics.converged)
                    .filter_map(|r| f(r).map(|v| (r.scenario.method, v)))
                    .collect();
                let Some(best) = scored.iter().min_by(|a, b| a.1.total_cmp(&b.1)) else { continue };
                cells += 1;
                wins += usize::from(matches!(best.0, Method::Cm3 | Method::Cm4));
            }
        }
        all &= cells > 0 && 2 * wins > cells;
        parts.push(format!("{name}: CM3 or CM4 lowest in {wins} of {cells}"));
    }
    Claim {
        claim: "RTM + MPC is best in T_max, t_d, t_s and d_eff (Fig. 61)".into(),
        holds: all,
        evidence: format!(
            "rule: per (experiment, seed), the converged run with the lowest value wins; holds where CM3 or CM4 wins in \
             more than half of the cells, for each of the four. {}.",
            parts.join("; ")
        ),
    }
}

/// Fig. 16 on the sim's cable, loop and sheet: `count` shapes each from babbling.
pub fn fitting_study(count: usize) -> anyhow::Result<Vec<StudyRow>> {
    let shapes = |object: Object| -> anyhow::Result<Vec<Vec<nalgebra::Point3<f64>>>> {
        let sim = ExperimentScenario::paper(object, Method::Cm3).sim_scenario()?;
        Ok(shapeservo_sim::babble(&sim, 5 * count, 3)?.iter().step_by(5).map(|s| s.c_k.clone()).collect())
    };
    let (cables, contours, sheets) = (shapes(Object::Cable)?, shapes(Object::Loop)?, shapes(Object::Sheet)?);
    let surface_box = NormBox::around(sheets.iter().flatten(), 0.01).context("the sim's sheets span no area")?;
    let config = StudyConfig { surface_box, timing_passes: 1, ..StudyConfig::default() };
    Ok(run_study(&config, &cables, &contours, &sheets)?)
}

/// The SPN's rollouts on a held-out babbling run, and the camera's noise floor on it.
#[derive(Debug, Clone)]
pub struct SpnEvaluation {
    /// The rollout errors against hold and the linear J_c.
    pub rollouts: EvalReport,
    /// [`crate::fill::camera_babbling_and_floor`]'s floor on the same run (m), and the
    /// states it is over.
    pub noise_floor_m: f64,
    pub floor_states: usize,
}

impl SpnEvaluation {
    /// The rollout table and a line on the floor.
    pub fn markdown(&self) -> String {
        format!(
            "{}\nThe camera's noise floor on this run: {:.3} mm per point (each of {} states extracted twice under independent depth noise, their mean distance ÷ √2): a predictor of the true shape scores that against the camera's points. One that knows the dynamics exactly but keeps its input's noise, as a model fed the last extraction does, scores the two extractions' mean distance, {:.3} mm. 0.8× the linear model's one-step error is {:.3} mm.\n",
            self.rollouts.markdown(),
            self.noise_floor_m * 1e3,
            self.floor_states,
            self.noise_floor_m * 1e3 * std::f64::consts::SQRT_2,
            self.rollouts.rows.first().map_or(f64::NAN, |r| 0.8 * r.linear_m * 1e3),
        )
    }
}

/// The held-out babbling run the SPN is scored on: its seed and length.
const HELD_OUT: (u64, usize) = (99, 300);

/// The SPN's rollout errors against hold and the linear J_c on a held-out babbling run.
pub fn spn_evaluation(object: Object, filler: &Filler) -> anyhow::Result<SpnEvaluation> {
    let Filler::Spn(predictor) = filler else {
        anyhow::bail!("the {} scenario does not use the SPN", object.name())
    };
    let scenario = ExperimentScenario::paper(object, Method::Cm3);
    let sim = scenario.sim_scenario()?;
    let train = crate::fill::camera_babbling(&scenario, &sim, crate::fill::TRAINING_SAMPLES, 7)?;
    let (held_out, noise_floor_m, floor_states) = crate::fill::camera_babbling_and_floor(&scenario, &sim, HELD_OUT.1, HELD_OUT.0)?;
    let linear = LinearJacobian::fit(&train)?;
    let predictor: &Predictor = predictor;
    let rollouts = shapeservo_gpu_predictor::evaluate(predictor, &linear, &held_out, &[1, 5, 10, 20], 5)?;
    Ok(SpnEvaluation { rollouts, noise_floor_m, floor_states })
}

/// The experiments' SPN of `object` (trained or taken from the cache, as a run would) and
/// its rollouts against hold and the linear J_c ([`spn_evaluation`]).
pub fn spn_rollouts(object: Object, options: &Options) -> anyhow::Result<SpnEvaluation> {
    let scenario = ExperimentScenario::paper(object, Method::Cm3);
    let filler = prepare(&scenario, &scenario.sim_scenario()?, &options.plan())?;
    spn_evaluation(object, &filler)
}

/// The CM3 runs `--all` adds for the occlusion-compensation table: each deformable
/// object's CM3 (whose own runs fill with the SPN) again filled by the linear J_c model,
/// by holding the last shape, and with a clear view, on every seed.
fn fill_comparison(deformable: &[Object], methods: &[Method], seeds: &[u64]) -> Vec<ExperimentScenario> {
    if !methods.contains(&Method::Cm3) {
        return Vec::new();
    }
    let mut out = Vec::new();
    for &object in deformable {
        for row in [FillRow::Linear, FillRow::Hold, FillRow::Truth, FillRow::Clear] {
            for &seed in seeds {
                let mut s = ExperimentScenario::paper(object, Method::Cm3);
                match row {
                    FillRow::Linear => s.fill = Fill::Linear,
                    FillRow::Hold => s.fill = Fill::Hold,
                    FillRow::Truth => s.fill = Fill::Truth,
                    FillRow::Clear => s.occluder = None,
                    FillRow::Spn => {}
                }
                s.seed = seed;
                s.name = format!("{}-{}-s{seed}", s.name, row.tag());
                out.push(s);
            }
        }
    }
    out
}

/// A row of the occlusion-compensation table: what filled the hidden points, or no
/// occluder at all.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FillRow {
    Spn,
    Linear,
    Hold,
    /// The next frame's clear view as the "prediction": the fusion's own floor.
    Truth,
    Clear,
}

impl FillRow {
    const ALL: [FillRow; 5] = [FillRow::Spn, FillRow::Linear, FillRow::Hold, FillRow::Truth, FillRow::Clear];

    fn of(r: &RunResult) -> Self {
        match (r.scenario.occluder.is_some(), r.scenario.fill) {
            (false, _) => FillRow::Clear,
            (true, Fill::Spn) => FillRow::Spn,
            (true, Fill::Linear) => FillRow::Linear,
            (true, Fill::Hold) => FillRow::Hold,
            (true, Fill::Truth) => FillRow::Truth,
        }
    }

    fn tag(self) -> &'static str {
        match self {
            FillRow::Spn => "spn",
            FillRow::Linear => "linear",
            FillRow::Hold => "hold",
            FillRow::Truth => "truth",
            FillRow::Clear => "clear",
        }
    }

    fn label(self) -> &'static str {
        match self {
            FillRow::Spn => "SPN",
            FillRow::Linear => "linear J_c",
            FillRow::Hold => "hold",
            FillRow::Truth => "the next clear view (fusion's floor)",
            FillRow::Clear => "clear view (SPN, no occluder)",
        }
    }
}

/// The first servo tick at which the run's true (clear-view) error is under its threshold.
fn reached(r: &RunResult) -> Option<usize> {
    r.trace.iter().position(|t| t.true_error < r.metrics.threshold)
}

/// The occluded ticks of a run that have a fill error: those on which the camera edge
/// published a fused shape.
fn filled_ticks(r: &RunResult) -> usize {
    r.trace.iter().filter(|t| t.occluded && t.fill_error_m.is_some()).count()
}

/// The mean fill errors of `a` and `b` over the occluded ticks on which both published a
/// fused shape (the same tick index of two runs of one seed), m; none without such a tick.
/// A held shape is published only for the first `max_consecutive_holds` occluded ticks,
/// while the fill error of every fill grows the longer the occluder stays, so a mean over
/// each run's own filled ticks favours hold.
fn fill_errors_on_common_ticks(a: &[TracePoint], b: &[TracePoint]) -> Option<(f64, f64)> {
    let both: Vec<(f64, f64)> = a
        .iter()
        .zip(b)
        .filter(|(x, y)| x.occluded && y.occluded)
        .filter_map(|(x, y)| Some((x.fill_error_m?, y.fill_error_m?)))
        .collect();
    let n = both.len() as f64;
    (!both.is_empty()).then(|| (both.iter().map(|p| p.0).sum::<f64>() / n, both.iter().map(|p| p.1).sum::<f64>() / n))
}

/// The mean of the values present, if any.
fn mean_of(values: impl Iterator<Item = Option<f64>>) -> Option<f64> {
    let v: Vec<f64> = values.flatten().collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The report's occlusion-compensation section: per object and fill, over the seeds, how
/// far the fill was from the clear view, how the planner's error differed from the
/// clear-view error while covered, the error's jump at the occluder's exit and the ticks
/// to converge against the same seed's clear-view run; the goals for occlusion compensation checked on the
/// means; and the fill error against the tick for the first seed (`fill-error.png`).
fn fill_section(runs: &[RunResult], out: &Path) -> anyhow::Result<String> {
    let mut md = String::from(
        "\n## Occlusion compensation, CM3 (§VII-E)\n\nEach deformable object's CM3 with its hidden points filled by the SPN \
         (the runs above), by the linear J_c model, by holding the last shape and by the next frame's clear view itself \
         (truth: what a predictor without error would offer, so its fill error is what the fusion itself costs), and \
         with no occluder, on the same seeds. Fill error: the mean distance of the hidden points, as fused, from the same points of the clear view, \
         over the occluded ticks. Occluded gap: the mean |planner's error − clear-view error| over the occluded ticks, \
         and exit jump: the largest jump of the planner's error at an exit of the occluder, both as fractions of \
         ‖s*−s_0‖. T_max ÷ clear: per seed, against the same seed's clear-view run, where both converged. T_max ends \
         where the arm stopped for good at the target: the planner may stop on filled shapes under the threshold, \
         but declares Done only once fully visible ones confirm it, so an occluded run that stops under the \
         occluder holds still until it leaves (waited: those ticks), and a seen shape over the threshold sends \
         it back to servoing (refuted rests). Reached ÷ clear: the same for the first tick at which the true (clear-view) error falls under the \
         threshold, where both runs reach it. Filled \
         ticks: the occluded ticks with a fused shape, which the fill error is the mean over (a held shape is \
         published for the camera edge's `max_consecutive_holds` frames in a row, then none until the object is seen \
         whole). Means ± sd over the seeds.\n\n| object | fill | converged | T_max | T_max ÷ clear | reached ÷ clear | \
         waited | refuted rests | filled ticks | fill error mm | occluded gap % | exit jump % | fallback ticks \
         |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut bars = Vec::new();
    let mut panels = Vec::new();
    for object in Object::ALL {
        let of = |row: FillRow| -> Vec<&RunResult> {
            runs.iter().filter(|r| r.scenario.object == object && FillRow::of(r) == row).collect()
        };
        if of(FillRow::Clear).is_empty() {
            continue;
        }
        let clear_ticks = |seed: u64| {
            of(FillRow::Clear).iter().find(|r| r.scenario.seed == seed && r.metrics.converged).map(|r| r.metrics.t_max as f64)
        };
        let clear_reached = |seed: u64| of(FillRow::Clear).iter().find(|r| r.scenario.seed == seed).and_then(|r| reached(r));
        let mut fill_means = Vec::new();
        for row in FillRow::ALL {
            let rs = of(row);
            if rs.is_empty() {
                continue;
            }
            let values = |f: &dyn Fn(&RunResult) -> Option<f64>| rs.iter().filter_map(|r| f(r)).collect::<Vec<f64>>();
            let ratio = values(&|r| {
                let clear = clear_ticks(r.scenario.seed)?;
                r.metrics.converged.then(|| r.metrics.t_max as f64 / clear)
            });
            let reached_ratio = values(&|r| Some(reached(r)? as f64 / clear_reached(r.scenario.seed)? as f64));
            let occluded = row != FillRow::Clear;
            let _ = writeln!(
                md,
                "| {} | {} | {} of {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                object.experiment(),
                row.label(),
                rs.iter().filter(|r| r.metrics.converged).count(),
                rs.len(),
                fmt_mean_sd(&values(&|r| r.metrics.converged.then_some(r.metrics.t_max as f64)), 0),
                if occluded { fmt_mean_sd(&ratio, 2) } else { "1".into() },
                if occluded { fmt_mean_sd(&reached_ratio, 2) } else { "1".into() },
                fmt_mean_sd(&values(&|r| r.metrics.converged.then_some(r.metrics.waited_for_view as f64)), 0),
                fmt_mean_sd(&values(&|r| Some(r.refuted_rests as f64)), 1),
                if occluded { fmt_mean_sd(&values(&|r| Some(filled_ticks(r) as f64)), 0) } else { "–".into() },
                if occluded { fmt_mean_sd(&values(&|r| r.metrics.fill_error_mean_m.map(|v| v * 1e3)), 2) } else { "–".into() },
                if occluded { fmt_mean_sd(&values(&|r| r.metrics.occluded_error_gap.map(|v| v * 1e2)), 1) } else { "–".into() },
                if occluded { fmt_mean_sd(&values(&|r| r.metrics.exit_jump.map(|v| v * 1e2)), 1) } else { "–".into() },
                fmt_mean_sd(&values(&|r| Some(r.metrics.fallback_ticks as f64)), 0),
            );
            fill_means.push((row, mean_of(rs.iter().map(|r| r.metrics.fill_error_mean_m))));
            if let Some(first) = rs.iter().min_by_key(|r| r.scenario.seed).filter(|_| occluded) {
                let line: Vec<(f64, f64)> =
                    first.trace.iter().enumerate().filter_map(|(k, t)| t.fill_error_m.map(|e| (k as f64, e * 1e3))).collect();
                panels.push((object, format!("{} (seed {})", row.label(), first.scenario.seed), line));
            }
            if row == FillRow::Spn {
                let mean = |v: &[f64]| mean_of(v.iter().copied().map(Some));
                let verdict = |m: f64| if m <= 1.2 { "" } else { ", **above the bar**" };
                bars.push(match (mean(&ratio), mean(&reached_ratio)) {
                    (Some(m), Some(q)) => format!(
                        "{}: the SPN's occluded run took {m:.2}× the clear view's ticks to converge (bar 1.2×){}, and \
                         {q:.2}× its ticks to bring the true error under the threshold{}",
                        object.experiment(),
                        verdict(m),
                        verdict(q)
                    ),
                    _ => format!("{}: no seed where both the SPN's and the clear view's runs converged", object.experiment()),
                });
            }
        }
        let mean = |row: FillRow| fill_means.iter().find(|(r, _)| *r == row).and_then(|(_, m)| *m);
        if let (Some(spn), Some(linear), Some(hold)) = (mean(FillRow::Spn), mean(FillRow::Linear), mean(FillRow::Hold)) {
            let met = spn <= 0.5 * hold && spn <= linear && (object != Object::Cable || spn <= 2e-3);
            let ticks = |row: FillRow| mean_of(of(row).iter().map(|r| Some(filled_ticks(r) as f64))).unwrap_or(0.0);
            // SPN ÷ hold per seed over the ticks both filled, then the mean over the seeds.
            let holds = of(FillRow::Hold);
            let common: Vec<f64> = of(FillRow::Spn)
                .iter()
                .filter_map(|s| {
                    let h = holds.iter().find(|h| h.scenario.seed == s.scenario.seed)?;
                    let (spn, hold) = fill_errors_on_common_ticks(&s.trace, &h.trace)?;
                    (hold > 0.0).then(|| spn / hold)
                })
                .collect();
            bars.push(format!(
                "{}: SPN fill error {:.2} mm, {:.2}× hold's and {:.2}× the linear model's (bars: 0.5× hold, 1× linear{}){}{}",
                object.experiment(),
                spn * 1e3,
                spn / hold,
                spn / linear,
                if object == Object::Cable { ", 2 mm" } else { "" },
                if met { "" } else { ", **not met**" },
                if ticks(FillRow::Hold) < ticks(FillRow::Spn) {
                    format!(
                        "; hold's error is over its first {:.0} occluded ticks only, the SPN's over {:.0}{}",
                        ticks(FillRow::Hold),
                        ticks(FillRow::Spn),
                        match mean_of(common.iter().copied().map(Some)) {
                            Some(m) => format!(
                                ". Over the ticks both filled, per seed: SPN {m:.2}× hold ({}, {} seeds)",
                                if m <= 0.5 { "bar met" } else { "**above the 0.5× bar**" },
                                common.len()
                            ),
                            None => String::new(),
                        }
                    )
                } else {
                    String::new()
                }
            ));
        }
    }
    md.push_str("\nAgainst the bars, on the means over the seeds:\n\n");
    for b in &bars {
        let _ = writeln!(md, "- {b}");
    }
    if !panels.is_empty() {
        crate::plot::fill_error(&panels, &out.join("fill-error.png"))?;
        md.push_str("\n![Fill error against the servo tick](fill-error.png)\n");
    }
    Ok(md)
}

/// Where `--all` leaves everything.
#[derive(Debug, Clone, Serialize)]
pub struct AllSummary {
    pub report: PathBuf,
    pub claims: Vec<Claim>,
}

fn bar(total: u64, progress: bool) -> ProgressBar {
    if !progress {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total);
    if let Ok(style) = ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} {msg}") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// The paper's `object` experiment with `method` and `seed`, named `<object>-<cm>-s<seed>`.
fn seeded(object: Object, method: Method, seed: u64) -> ExperimentScenario {
    let mut s = ExperimentScenario::paper(object, method);
    s.seed = seed;
    s.name = format!("{}-s{seed}", s.name);
    s
}

/// `f` over `items` on `jobs` threads, each with its own state from `init`; the results
/// in the order of `items`.
fn parallel_map<T: Sync, S, R: Send>(
    items: &[T],
    jobs: usize,
    init: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, &T) -> anyhow::Result<R> + Sync,
) -> anyhow::Result<Vec<R>> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots: std::sync::Mutex<Vec<Option<anyhow::Result<R>>>> = std::sync::Mutex::new(items.iter().map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, items.len().max(1)) {
            scope.spawn(|| {
                let mut state = init();
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(item) = items.get(i) else { break };
                    let result = f(&mut state, item);
                    if let Ok(mut slots) = slots.lock() {
                        slots[i] = Some(result);
                    }
                }
            });
        }
    });
    let slots = slots.into_inner().map_err(|_| anyhow::anyhow!("a worker thread panicked"))?;
    slots.into_iter().map(|r| r.context("an item was never run")?).collect()
}

/// Runs `scenarios` on `options.jobs` threads; the results come in the order given. Each
/// thread prepares its own fillers, from the object's paper scenario as the caller did, so
/// that a filler does not depend on which seed a thread happened to run first (an SPN
/// loads from the model cache the caller filled; the linear model is fitted once per
/// thread and object, on the same babbling).
fn run_parallel(scenarios: &[ExperimentScenario], options: &Options, bar: &ProgressBar) -> anyhow::Result<Vec<RunResult>> {
    parallel_map(scenarios, options.jobs, Vec::<(Object, Fill, Filler)>::new, |own, scenario| {
        let key = (scenario.object, scenario.fill);
        if !own.iter().any(|(o, f, _)| (*o, *f) == key) {
            let mut base = ExperimentScenario::paper(scenario.object, Method::Cm3);
            base.fill = scenario.fill;
            own.push((key.0, key.1, prepare(&base, &base.sim_scenario()?, &options.plan())?));
        }
        let filler = &own.iter().find(|(o, f, _)| (*o, *f) == key).context("a filler was just prepared")?.2;
        let result = run_with(scenario, filler, options).with_context(|| format!("running {}", scenario.name));
        bar.set_message(format!("{} {} seed {}", scenario.object.experiment(), scenario.method.label(), scenario.seed));
        bar.inc(1);
        result
    })
}

/// Runs everything and writes `<out>/report.md` with its PNGs.
pub fn run_all(options: &Options, objects: &[Object], methods: &[Method]) -> anyhow::Result<AllSummary> {
    create_dir(&options.out_dir)?;
    let deformable: Vec<Object> = objects.iter().copied().filter(|o| *o != Object::Plate).collect();
    anyhow::ensure!(!options.seeds.is_empty(), "--all needs at least one seed");
    let fill_scenarios = fill_comparison(&deformable, methods, &options.seeds);
    let jobs = (objects.len() * methods.len() * options.seeds.len() + fill_scenarios.len() + deformable.len() * 2 + 1) as u64;
    let bar = bar(jobs, options.progress);
    let quiet = Options { progress: false, ..options.clone() };

    // One filler per object, shared by its four methods: the SPNs are trained (or loaded)
    // first, so that the progress bar moves evenly afterwards.
    let mut fillers = Vec::new();
    for object in objects {
        bar.set_message(format!("predictor for the {}", object.name()));
        let scenario = ExperimentScenario::paper(*object, Method::Cm3);
        fillers.push((*object, prepare(&scenario, &scenario.sim_scenario()?, &options.plan())?));
    }
    let scenarios: Vec<ExperimentScenario> = objects
        .iter()
        .flat_map(|o| methods.iter().flat_map(move |m| options.seeds.iter().map(move |s| seeded(*o, *m, *s))))
        .collect();
    let mut runs = run_parallel(&[scenarios.as_slice(), fill_scenarios.as_slice()].concat(), &quiet, &bar)?;
    let fill_runs = runs.split_off(scenarios.len());
    bar.set_message("Fig. 23");
    let cells: Vec<(Object, u64)> = deformable.iter().flat_map(|o| options.seeds.iter().map(move |s| (*o, *s))).collect();
    let studies = parallel_map(&cells, options.jobs, || (), |(), (object, seed)| study(*object, 200, *seed).map(|s| (*seed, s)))?;
    bar.inc(deformable.len() as u64);
    let mut spn = Vec::new();
    for (object, filler) in fillers.iter().filter(|(o, _)| deformable.contains(o)) {
        bar.set_message(format!("SPN rollouts on the {}", object.name()));
        spn.push((*object, spn_evaluation(*object, filler)?));
        bar.inc(1);
    }
    bar.set_message("Fig. 16");
    let fitting = fitting_study(40)?;
    bar.inc(1);
    bar.finish_with_message("done");

    let mut claims = claims_fitting(&fitting);
    claims.extend(claims_rtm(&studies));
    claims.extend([claim_cm3_best(&runs), claim_workspace(&runs), claim_fig61(&runs)]);
    // Fig. 23's curves are the first seed's.
    let first: Vec<JacobianStudy> =
        studies.iter().filter(|(seed, _)| Some(seed) == options.seeds.first()).map(|(_, s)| s.clone()).collect();
    let report = write_report(options, &runs, &fill_runs, &first, &spn, &fitting, &claims)?;
    Ok(AllSummary { report, claims })
}

fn write_report(
    options: &Options,
    runs: &[RunResult],
    fill_runs: &[RunResult],
    studies: &[JacobianStudy],
    spn: &[(Object, SpnEvaluation)],
    fitting: &[StudyRow],
    claims: &[Claim],
) -> anyhow::Result<PathBuf> {
    let out = &options.out_dir;
    let mut md = String::from("# shapeservo on the simulated world: the paper's evaluation\n\n");
    md.push_str(
        "Produced by `shapeservo experiment --all`. Every run is in-process on the `sim` crate's world, through the \
         camera edge's extraction and fusion, the shape predictor and the planner's control core, with a moving \
         occluder during servoing. Per-run logs, metrics and plots are in the folders beside this file.\n\n",
    );
    md.push_str(
        "## The paper's findings, checked\n\nEach claim as the paper states it, with the rule it is scored by and the \
         number of seeds in which it holds. The SPN's rollouts (§VII-E) are a measurement below, not a claim of the \
         paper.\n\n| finding | holds here | evidence |\n|---|---|---|\n",
    );
    for c in claims {
        let _ = writeln!(md, "| {} | {} | {} |", c.claim, if c.holds { "yes" } else { "**no**" }, c.evidence.trim());
    }

    md.push_str("\n## Shape servoing, Exp1–Exp4 (§VII-F, Figs. 64 and 61)\n\n");
    md.push_str(
        "CM1 = IEM and CM2 = UKF, each with a one-step saturated controller and no workspace rows; CM3 and CM4 = RTM \
         (η = 10) with the MPC of §VI, h = 5 and 15, with saturation and workspace rows. The task workspace is the box \
         spanned by the start and the demonstrated target, 1 cm larger on every side. The deformable objects are \
         filled by the SPN during occlusion, the rigid plate by the linear J_c model.\n\n",
    );
    let seeds = seeds_of(runs);
    let _ = writeln!(
        md,
        "Each experiment ran with seeds {} (the seed moves the occluder and draws the depth noise). T_max, t_d, t_s \
         and d_eff are over the converged runs; T_max ends where the arm stopped for good (a rest on filled shapes \
         counts from where it began, once seen shapes confirmed it). The final error is the median over {} clear \
         views of the object at rest, each with its own depth noise, over all runs, as a multiple of the run's \
         threshold (5 % of ‖s*−s_0‖). Every run's row is in [runs.md](runs.md).\n",
        seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", "),
        shapeservo_cell::FINAL_VIEWS
    );
    md.push_str(SEEDS_HEADER);
    let mut per_run = String::from(METRICS_HEADER);
    for object in Object::ALL {
        for method in Method::ALL {
            let of: Vec<&RunResult> = runs.iter().filter(|r| r.scenario.object == object && r.scenario.method == method).collect();
            if of.is_empty() {
                continue;
            }
            md.push_str(&seeds_row(&of));
            md.push('\n');
            for r in &of {
                let _ = writeln!(per_run, "{}", metrics_row(r));
            }
        }
    }
    let goal = convergence_goal(runs);
    let _ = writeln!(md, "\n{goal}");
    let runs_md = out.join("runs.md");
    std::fs::write(&runs_md, format!("# Every run of the last `--all`\n\n{per_run}"))
        .with_context(|| format!("cannot write {}", runs_md.display()))?;
    for r in runs.iter().filter(|r| r.aborted.is_some()) {
        let _ = writeln!(
            md,
            "\n{} {} (seed {}) stopped early: {}.",
            r.scenario.object.experiment(),
            r.scenario.method.label(),
            r.scenario.seed,
            r.aborted.as_deref().unwrap_or("")
        );
    }
    // The fill comparison takes every seed's CM3 of a deformable object beside its own runs.
    let compared: Vec<RunResult> = runs
        .iter()
        .filter(|r| r.scenario.method == Method::Cm3 && r.scenario.object != Object::Plate)
        .chain(fill_runs)
        .cloned()
        .collect();
    // The figures show the first seed's runs.
    let first = seeds.first().copied().unwrap_or(1);
    let runs: Vec<RunResult> = runs.iter().filter(|r| r.scenario.seed == first).cloned().collect();
    let runs = runs.as_slice();
    let mut groups = Vec::new();
    for object in Object::ALL {
        let of: Vec<&RunResult> = runs.iter().filter(|r| r.scenario.object == object).collect();
        if of.is_empty() {
            continue;
        }
        let png = format!("fig64-{}.png", object.name());
        crate::plot::fig64(&format!("{} under a moving occluder", object.experiment()), &of, &out.join(&png))?;
        let _ = writeln!(md, "\n### {}\n\n![{}]({png})\n", object.experiment(), object.experiment());
        if let Some(r) = of.iter().find(|r| r.observation_error_m.is_some()) {
            let _ = writeln!(
                md,
                "The camera edge's points lie {:.2} mm (mean) from the sim's true curve on clear frames ({} run).",
                r.observation_error_m.unwrap_or_default() * 1e3,
                r.scenario.method.label()
            );
        }
        groups.push((object.experiment().split(" / ").next().unwrap_or("").to_owned(), of));
    }
    crate::plot::fig61(&groups, &out.join("fig61.png"))?;
    md.push_str("\n### Fig. 61\n\n![Fig. 61](fig61.png)\n");

    if !studies.is_empty() {
        crate::plot::fig23(studies, &out.join("fig23.png"))?;
        let _ = writeln!(
            md,
            "\n## Jacobian estimation (§VII-D, Fig. 23)\n\nEach estimator sees the same {} babbling steps per object, \
             after a shared least-squares Ĵ_0 from {} warm-up steps. T1 is open loop from the first scored step. The \
             table and the figure are the first babbling seed's; the claims above use every seed.\n\n{}\n![Fig. 23](fig23.png)\n",
            studies[0].steps,
            crate::jacobian::WARMUP,
            crate::jacobian::markdown(studies)
        );
    }

    if !fill_runs.is_empty() {
        md.push_str(&fill_section(&compared, out)?);
    }

    if !spn.is_empty() {
        md.push_str("\n## Shape prediction during occlusion (§VII-E, Fig. 18)\n\nMean per-point error of open-loop rollouts on a held-out babbling run (seed 99, 300 transitions).\n");
        for (object, report) in spn {
            let _ = writeln!(md, "\n### {}\n\n{}", object.name(), report.markdown());
        }
        for r in runs.iter().filter(|r| r.scenario.method == Method::Cm3 && r.scenario.fill == Fill::Spn) {
            if let Some(s) = &r.occlusion_snapshot {
                let png = format!("fig18-{}.png", r.scenario.object.name());
                let seen = s.visible.iter().filter(|v| **v).count();
                crate::plot::fig18(
                    &format!("{}: servo tick {}, {seen} of {} points seen", r.scenario.object.experiment(), s.servo_tick, s.visible.len()),
                    &s.truth,
                    &s.fused,
                    &s.visible,
                    &out.join(&png),
                )?;
                let _ = writeln!(md, "\n![{}]({png})", r.scenario.object.name());
            }
        }
    }

    md.push_str("\n## Fitting (§VII-C, Fig. 16) on the sim's shapes\n");
    md.push_str(&markdown_table(fitting));
    let path = out.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("cannot write {}", path.display()))?;
    write_json(&out.join("claims.json"), &claims)?;
    Ok(path)
}

/// The success rate of each method at each level of each factor of the grid, over all
/// the other factors: the groups of the sweep's bar chart (one bar group per level, so
/// that a 27-cell grid still gives readable labels).
fn sweep_marginals(grid: &SweepGrid, cells: &[SweepCell]) -> Vec<(String, Vec<(Method, f64)>)> {
    type Pick = fn(&SweepCell) -> f64;
    let factors: [(&[f64], Pick, &dyn Fn(f64) -> String); 3] = [
        (&grid.stiffness, |c| c.stiffness_scale, &|v| format!("stiffness ×{v}")),
        (&grid.sizes, |c| c.size_scale, &|v| format!("length ×{v}")),
        (&grid.occluder_sizes, |c| c.occluder_size_m, &|v| format!("occluder {:.0} cm", v * 100.0)),
    ];
    let mut groups = Vec::new();
    for (levels, pick, label) in factors {
        for &level in levels {
            let rates = grid
                .methods
                .iter()
                .map(|&m| {
                    let of: Vec<&SweepCell> = cells.iter().filter(|c| c.method == m && pick(c) == level).collect();
                    let ok = of.iter().filter(|c| c.converged).count();
                    (m, ok as f64 / of.len().max(1) as f64)
                })
                .collect();
            groups.push((label(level), rates));
        }
    }
    groups
}

/// One cell of the robustness sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SweepCell {
    pub stiffness_scale: f64,
    pub size_scale: f64,
    pub occluder_size_m: f64,
    pub seed: u64,
    pub method: Method,
    pub converged: bool,
    pub t_max: u64,
    pub final_error: f64,
    pub threshold: f64,
    pub error: Option<String>,
}

/// The grid of the sweep.
#[derive(Debug, Clone)]
pub struct SweepGrid {
    pub object: Object,
    pub stiffness: Vec<f64>,
    pub sizes: Vec<f64>,
    pub occluder_sizes: Vec<f64>,
    pub seeds: Vec<u64>,
    pub methods: Vec<Method>,
    pub max_ticks: u64,
}

/// Runs every cell of `grid` with the default object's SPN (so stiffness and size are
/// also a test of a model trained on another object), and writes `sweep.md`,
/// `sweep.json` and `sweep.png`. A run that fails counts as not converged, with its error.
pub fn sweep(grid: &SweepGrid, options: &Options) -> anyhow::Result<Vec<SweepCell>> {
    create_dir(&options.out_dir)?;
    let base = ExperimentScenario::paper(grid.object, Method::Cm3);
    let filler = prepare(&base, &base.sim_scenario()?, &options.plan())?;
    let total = grid.stiffness.len() * grid.sizes.len() * grid.occluder_sizes.len() * grid.seeds.len() * grid.methods.len();
    let bar = bar(total as u64, options.progress);
    let mut cells = Vec::new();
    for &k in &grid.stiffness {
        for &l in &grid.sizes {
            for &o in &grid.occluder_sizes {
                for &seed in &grid.seeds {
                    for &method in &grid.methods {
                        let mut s = ExperimentScenario::paper(grid.object, method);
                        s.name = format!("sweep-k{k}-l{l}-o{o}-s{seed}-{}", method.label());
                        s.stiffness_scale = k;
                        s.size_scale = l;
                        s.seed = seed;
                        s.max_ticks = grid.max_ticks;
                        if let Some(occ) = s.occluder.as_mut() {
                            occ.size_m = o;
                        }
                        bar.set_message(s.name.clone());
                        let cell = match run(&s, &filler, None) {
                            Ok(r) => SweepCell {
                                stiffness_scale: k,
                                size_scale: l,
                                occluder_size_m: o,
                                seed,
                                method,
                                converged: r.metrics.converged,
                                t_max: r.metrics.t_max,
                                final_error: r.metrics.final_error,
                                threshold: r.metrics.threshold,
                                error: None,
                            },
                            Err(e) => SweepCell {
                                stiffness_scale: k,
                                size_scale: l,
                                occluder_size_m: o,
                                seed,
                                method,
                                converged: false,
                                t_max: 0,
                                final_error: f64::NAN,
                                threshold: f64::NAN,
                                error: Some(format!("{e:#}")),
                            },
                        };
                        cells.push(cell);
                        bar.inc(1);
                    }
                }
            }
        }
    }
    bar.finish_and_clear();
    write_json(&options.out_dir.join("sweep.json"), &cells)?;
    let mut md = format!(
        "# Robustness sweep: {} ({} runs, tick budget {})\n\nSuccess = the planner declared convergence (error below 5 % of the initial error) within the budget.\n\n",
        grid.object.experiment(),
        cells.len(),
        grid.max_ticks
    );
    let groups = sweep_marginals(grid, &cells);
    let mut table = String::from("| stiffness × | size × | occluder m |");
    for m in &grid.methods {
        let _ = write!(table, " {} |", m.label());
    }
    table.push_str("\n|---|---|---|");
    table.push_str(&"---|".repeat(grid.methods.len()));
    table.push('\n');
    for &k in &grid.stiffness {
        for &l in &grid.sizes {
            for &o in &grid.occluder_sizes {
                let _ = write!(table, "| {k} | {l} | {o} |");
                for &m in &grid.methods {
                    let of: Vec<&SweepCell> = cells
                        .iter()
                        .filter(|c| c.method == m && c.stiffness_scale == k && c.size_scale == l && c.occluder_size_m == o)
                        .collect();
                    let ok = of.iter().filter(|c| c.converged).count();
                    let _ = write!(table, " {ok}/{} |", of.len());
                }
                table.push('\n');
            }
        }
    }
    md.push_str(&table);
    md.push_str("\n| method | success rate |\n|---|---|\n");
    for &m in &grid.methods {
        let of: Vec<&SweepCell> = cells.iter().filter(|c| c.method == m).collect();
        let ok = of.iter().filter(|c| c.converged).count();
        let _ = writeln!(md, "| {} {} | {ok}/{} |", m.label(), m.description(), of.len());
    }
    let failures: Vec<&SweepCell> = cells.iter().filter(|c| c.error.is_some()).collect();
    if !failures.is_empty() {
        md.push_str("\nRuns that stopped with an error:\n\n");
        for c in failures {
            let _ = writeln!(md, "- k{} l{} o{} seed {} {}: {}", c.stiffness_scale, c.size_scale, c.occluder_size_m, c.seed, c.method.label(), c.error.as_deref().unwrap_or(""));
        }
    }
    md.push_str("\n![success rates](sweep.png)\n");
    crate::plot::success_rates(&groups, &options.out_dir.join("sweep.png"))?;
    std::fs::write(options.out_dir.join("sweep.md"), md).context("writing sweep.md")?;
    Ok(cells)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fill comparison adds, per deformable object and seed, its CM3 filled by the
    /// linear model, by holding and with no occluder, each named apart and each told
    /// apart again by the report's rows; nothing without CM3.
    #[test]
    fn the_fill_comparison_runs_each_objects_cm3_with_every_other_fill_and_a_clear_view() {
        let runs = fill_comparison(&[Object::Cable, Object::Sheet], &Method::ALL, &[1, 2]);
        assert_eq!(runs.len(), 2 * 4 * 2);
        let mut names: Vec<&str> = runs.iter().map(|s| s.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), runs.len(), "{names:?}");
        for object in [Object::Cable, Object::Sheet] {
            for (row, seed) in [FillRow::Linear, FillRow::Hold, FillRow::Truth, FillRow::Clear].into_iter().flat_map(|r| [(r, 1), (r, 2)]) {
                let s = runs
                    .iter()
                    .find(|s| s.object == object && s.seed == seed && s.name.contains(&format!("-{}-", row.tag())))
                    .unwrap_or_else(|| panic!("no {row:?} run of the {} with seed {seed}", object.name()));
                assert_eq!(s.method, Method::Cm3);
                let (fill, occluded) = match row {
                    FillRow::Linear => (Fill::Linear, true),
                    FillRow::Hold => (Fill::Hold, true),
                    FillRow::Truth => (Fill::Truth, true),
                    _ => (Fill::Spn, false),
                };
                assert_eq!((s.fill, s.occluder.is_some()), (fill, occluded), "{}", s.name);
            }
        }
        assert!(fill_comparison(&[Object::Cable], &[Method::Cm1, Method::Cm4], &[1]).is_empty());
    }

    fn occluded_tick(tick: u64, fill_error_m: Option<f64>) -> TracePoint {
        TracePoint {
            tick,
            error: Some(0.01),
            true_error: 0.01,
            r: [0.0; 3],
            u: [0.0; 3],
            applied: [0.0; 3],
            q3: None,
            t1: None,
            t2: None,
            confirming: false,
            occluded: fill_error_m.is_some(),
            visible_fraction: 0.8,
            fallback: false,
            fill_error_m,
            seen_shift_m: None,
        }
    }

    /// Two fills compared on the ticks both filled: a fill that stops publishing (hold,
    /// after its holds run out) is not credited with the small errors of its first ticks
    /// against the other's whole occlusion.
    #[test]
    fn fills_are_compared_on_the_ticks_both_filled() {
        let spn: Vec<TracePoint> = (0..6).map(|k| occluded_tick(k, Some(0.001 * (k + 1) as f64))).collect();
        let mut hold: Vec<TracePoint> = (0..6).map(|k| occluded_tick(k, Some(0.004 * (k + 1) as f64))).collect();
        for t in &mut hold[3..] {
            t.fill_error_m = None;
        }
        let (a, b) = fill_errors_on_common_ticks(&spn, &hold).expect("three ticks in common");
        assert!((a - 0.002).abs() < 1e-12 && (b - 0.008).abs() < 1e-12, "{a} {b}");
        // Each over its own ticks, the SPN (3.5 mm) would look 0.44× hold (8 mm); on the
        // same ticks it is 0.25×.
        let clear: Vec<TracePoint> = (0..6).map(|k| occluded_tick(k, None)).collect();
        assert_eq!(fill_errors_on_common_ticks(&spn, &clear), None);
    }
}
