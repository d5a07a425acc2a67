//! Integration tests of the SPN crate on an analytic deformable model: a sagging
//! curve from a fixed anchor to the gripper, whose sag depends smoothly on the
//! gripper position (the sim crate's babbling is used by the evaluation example).
// Helpers outside #[test] functions panic on setup failures too.
#![allow(clippy::expect_used)]

use std::sync::OnceLock;

use shapeservo_gpu_predictor::config::{CMLP_FEATURE_DIM, DISCRIMINATOR_LATENT_DIM};
use shapeservo_gpu_predictor::dataset::{
    build_inputs, fit_normalisation, mean_point_error, rollout_starts, split, split_in_runs, Base,
};
use shapeservo_gpu_predictor::model::{Discriminator, SpnNet};
use shapeservo_gpu_predictor::package::{decode_weights_into, encode_weights};
use shapeservo_gpu_predictor::train::untrained;
use shapeservo_gpu_predictor::*;
use tch::{nn, Device, Kind, Tensor};

const N: usize = 16;

/// Shape of the sagging curve for a gripper at r: anchor (0,0,0) to r, sag grows
/// with the slack (1.2 m rest length minus the chord).
fn curve(r: [f64; 3], n: usize) -> Vec<[f64; 3]> {
    let chord = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    let sag = 0.5 * (1.2 - chord).max(0.0) + 0.05 * r[1];
    (0..n)
        .map(|j| {
            let t = j as f64 / (n - 1) as f64;
            let bend = (std::f64::consts::PI * t).sin();
            [t * r[0] + 0.03 * bend * r[1], t * r[1], t * r[2] - sag * bend]
        })
        .collect()
}

/// A contiguous babbling trajectory of the analytic model.
fn trajectory(samples: usize, seed: u64, n: usize) -> Vec<Sample> {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut rnd = move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    let dt = 0.1;
    let mut r = [0.8, 0.0, 0.1];
    let mut u = [0.0; 3];
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples {
        for a in 0..3 {
            u[a] = (0.8 * u[a] + 0.6 * 0.05 * rnd()).clamp(-0.05, 0.05);
            let lo = [0.6, -0.2, -0.1][a];
            let hi = [1.0, 0.2, 0.3][a];
            if r[a] + u[a] * dt < lo {
                u[a] = u[a].abs();
            }
            if r[a] + u[a] * dt > hi {
                u[a] = -u[a].abs();
            }
        }
        let next = [r[0] + u[0] * dt, r[1] + u[1] * dt, r[2] + u[2] * dt];
        out.push(Sample { input: PredictInput { c_k: curve(r, n), r_k: r, u_k: u }, c_next: curve(next, n) });
        r = next;
    }
    out
}

fn quick_options(seed: u64, epochs: usize) -> TrainOptions {
    TrainOptions {
        max_epochs: epochs,
        batch_size: 32,
        learning_rate: 1e-3,
        zeta_mre: 0.95,
        patience: 100,
        seed,
        device: Device::Cpu,
        ..TrainOptions::default()
    }
}

/// Two small trained packages (different seeds), trained once per test binary.
fn packages() -> &'static (Vec<u8>, Vec<u8>, ModelPackage) {
    static P: OnceLock<(Vec<u8>, Vec<u8>, ModelPackage)> = OnceLock::new();
    P.get_or_init(|| {
        let data = trajectory(100, 1, N);
        let cfg = SpnConfig::new("cable", N);
        let a = train(&data, &cfg, &quick_options(1, 2)).expect("train a");
        let b = train(&data, &cfg, &quick_options(2, 2)).expect("train b");
        (a.to_bytes().expect("bytes a"), b.to_bytes().expect("bytes b"), a)
    })
}

fn compat() -> Compatibility {
    Compatibility { object_kind: "cable".into(), n_points: N }
}

fn no_warm_up() -> WorkerOptions {
    WorkerOptions { max_batch: 16, warm_up_iterations: 1, ..WorkerOptions::default() }
}

#[test]
fn every_layer_has_the_papers_size() {
    let vs = nn::VarStore::new(Device::Cpu);
    let net = SpnNet::new(&vs.root(), 32);
    let cfg = SpnConfig::new("cable", 32);
    let data = trajectory(3, 3, 32);
    let inputs: Vec<&PredictInput> = data.iter().map(|s| &s.input).collect();
    let x = build_inputs(&inputs, &cfg, &Normalisation::identity(), Device::Cpu).expect("inputs");
    // N×9, N/δ×9, N/δ²×9 per sample (§IV-A), channels first for 1×1 convolutions.
    assert_eq!(x.high.size(), vec![3, 9, 32]);
    assert_eq!(x.mid.size(), vec![3, 9, 16]);
    assert_eq!(x.low.size(), vec![3, 9, 8]);
    let v1 = net.cmlp_features(0, &x.high, false);
    assert_eq!(v1.size(), vec![3, CMLP_FEATURE_DIM]);
    assert_eq!(CMLP_FEATURE_DIM, 1920);
    assert_eq!(net.cmlp_features(2, &x.low, false).size(), vec![3, 1920]);
    assert_eq!(net.feature_matrix(&x.high, &x.mid, &x.low, false).size(), vec![3, 1920, 3]);
    assert_eq!(net.forward_t(&x.high, &x.mid, &x.low, false).size(), vec![3, 32, 3]);
    let dvs = nn::VarStore::new(Device::Cpu);
    let disc = Discriminator::new(&dvs.root());
    let shapes = Tensor::randn([3, 32, 3], (Kind::Float, Device::Cpu));
    assert_eq!(DISCRIMINATOR_LATENT_DIM, 1792);
    assert_eq!(disc.latent(&shapes, false).size(), vec![3, 1792]);
    assert_eq!(disc.logits(&shapes, false).size(), vec![3, 1]);
    // Λ and Σ are r_k and u_k tiled over every point.
    let r0 = x.high.get(0).get(3);
    let r = Vec::<f32>::try_from(&r0).expect("r row");
    assert!(r.iter().all(|v| (*v as f64 - data[0].input.r_k[0]).abs() < 1e-6));
}

#[test]
fn config_rejects_resolutions_that_do_not_divide() {
    assert!(SpnConfig::new("cable", 64).validate().is_ok());
    assert!(SpnConfig::new("cable", 30).validate().is_err());
    let mut c = SpnConfig::new("cable", 16);
    c.delta = 1;
    assert!(c.validate().is_err());
    assert!(SpnConfig::new("", 16).validate().is_err());
}

#[test]
fn split_is_80_20_and_seeded() {
    let data = trajectory(50, 4, N);
    let (tr, va) = split(&data, 0.2, 9).expect("split");
    assert_eq!((tr.len(), va.len()), (40, 10));
    let (tr2, _) = split(&data, 0.2, 9).expect("split");
    assert_eq!(tr, tr2);
    let (tr3, _) = split(&data, 0.2, 10).expect("split");
    assert_ne!(tr, tr3);
    assert!(split(&data[..1], 0.2, 0).is_err());
}

#[test]
fn normalisation_is_identity_when_off_and_finite_when_on() {
    let data = trajectory(40, 5, N);
    let mut cfg = SpnConfig::new("cable", N);
    cfg.normalise = false;
    assert_eq!(fit_normalisation(&data, &cfg, Base::shape()).expect("norm"), Normalisation::identity());
    cfg.normalise = true;
    let norm = fit_normalisation(&data, &cfg, Base::shape()).expect("norm");
    norm.validate().expect("valid");
    assert!(norm.delta_scale < norm.c_scale, "steps are smaller than the shape");
}

#[test]
fn short_training_lowers_the_validation_loss() {
    let data = trajectory(120, 6, N);
    let cfg = SpnConfig::new("cable", N);
    let pkg = train(&data, &cfg, &quick_options(3, 6)).expect("train");
    let t = &pkg.metadata.training;
    assert_eq!((t.train_samples, t.validation_samples), (96, 24));
    assert_eq!(t.validation_loss.len(), t.epochs_run);
    let first = t.validation_loss[0];
    let best = t.validation_loss.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(best < 0.8 * first, "validation loss {:?}", t.validation_loss);
    assert!(t.validation_mean_point_error_m.is_finite() && t.validation_mean_point_error_m > 0.0);
    // The package round-trips and its canary is one of the validation samples.
    let back = ModelPackage::from_bytes(&pkg.to_bytes().expect("bytes")).expect("parse");
    assert_eq!(back, pkg);
    let p = Predictor::from_package(&back, Device::Cpu).expect("load");
    let err = p.canary_error().expect("canary");
    assert!((err - pkg.metadata.canary.expected_error_m).abs() < 1e-6);
}

/// A package written before `validation_linear_error_m` existed reads back to the same
/// bytes, so its id (the checksum's) does not change when a service loads and re-encodes it.
#[test]
fn a_package_without_the_linear_baseline_keeps_its_bytes_and_id() {
    let (_, _, trained) = packages();
    let mut old = trained.clone();
    old.metadata.training.validation_linear_error_m = None;
    let bytes = old.to_bytes().expect("bytes");
    let text = String::from_utf8_lossy(&bytes);
    assert!(!text.contains("validation_linear_error_m"));
    // Nor do the fields of the later architectures appear in a package of the paper's.
    for field in ["\"base\"", "\"head\"", "linear_jacobian"] {
        assert!(!text.contains(field), "{field} in a paper package");
    }
    let back = ModelPackage::from_bytes(&bytes).expect("parse");
    assert_eq!(back.to_bytes().expect("bytes"), bytes);
    assert_eq!(back.id().expect("id"), old.id().expect("id"));
    // A new package carries the figure and keeps it.
    assert!(trained.metadata.training.validation_linear_error_m.is_some());
    let again = ModelPackage::from_bytes(&trained.to_bytes().expect("bytes")).expect("parse");
    assert_eq!(again.metadata.training.validation_linear_error_m, trained.metadata.training.validation_linear_error_m);
}

#[test]
fn a_training_set_with_a_bad_sample_is_refused_naming_it() {
    let cfg = SpnConfig::new("cable", N);
    let train_on = |data: &[Sample]| train(data, &cfg, &quick_options(3, 1)).map(|_| ()).expect_err("a bad sample was trained on");
    let mut nan = trajectory(40, 6, N);
    nan[17].input.c_k[3][1] = f64::NAN;
    let mut inf = trajectory(40, 6, N);
    inf[5].c_next[0][2] = f64::INFINITY;
    let mut short = trajectory(40, 6, N);
    short[29].c_next.pop();
    let mut bad_u = trajectory(40, 6, N);
    bad_u[2].input.u_k[0] = f64::NEG_INFINITY;
    let got_short = format!("got {}", N - 1);
    for (data, sample, what) in [(&nan, 17, "non-finite"), (&inf, 5, "finite points"), (&short, 29, got_short.as_str()), (&bad_u, 2, "non-finite")] {
        let error = train_on(data).to_string();
        assert!(error.contains(&format!("sample {sample}:")) && error.contains(what), "{error}");
    }
    // The training set's N against the model's: the first wrong sample is named.
    let error = train(&trajectory(40, 6, N), &SpnConfig::new("cable", 2 * N), &quick_options(3, 1)).map(|_| ()).unwrap_err().to_string();
    assert!(error.contains("sample 0:") && error.contains(&format!("the model expects {}", 2 * N)), "{error}");
}

#[test]
fn corrupt_wrong_n_and_nan_packages_are_rejected_while_the_old_model_serves() {
    let (a, _, pkg_a) = packages();
    let registry = ModelRegistry::start(a, compat(), Device::Cpu, no_warm_up()).expect("start");
    let handle = registry.handle();
    let id_a = registry.active_model_id();
    let input = pkg_a.metadata.canary.sample.input.clone();

    let mut corrupt = a.clone();
    let mid = corrupt.len() / 2;
    corrupt[mid] ^= 0x40;
    assert!(matches!(registry.install(&corrupt), Err(PredictorError::ChecksumMismatch { .. })));
    assert!(matches!(registry.install(&a[..a.len() - 5]), Err(PredictorError::ChecksumMismatch { .. })));

    let canary32 = trajectory(1, 7, 32).remove(0);
    let wrong_n = untrained(&SpnConfig::new("cable", 32), canary32, 0, Device::Cpu).expect("pkg32");
    assert!(matches!(registry.install(&wrong_n.to_bytes().expect("b")), Err(PredictorError::Incompatible(_))));
    let mut wrong_kind = pkg_a.clone();
    wrong_kind.metadata.config.object_kind = "sheet".into();
    assert!(matches!(registry.install(&wrong_kind.to_bytes().expect("b")), Err(PredictorError::Incompatible(_))));

    // Valid checksum, valid metadata, but weights that make NaN.
    let vs = nn::VarStore::new(Device::Cpu);
    let _net = SpnNet::new(&vs.root(), N as i64);
    decode_weights_into(&pkg_a.weights, &vs).expect("decode");
    let mut bias = vs.variables().remove("head.bias").expect("head bias");
    let _ = tch::no_grad(|| bias.fill_(f64::NAN));
    let mut nan_pkg = pkg_a.clone();
    nan_pkg.weights = encode_weights(&vs).expect("encode");
    assert!(matches!(registry.install(&nan_pkg.to_bytes().expect("b")), Err(PredictorError::CanaryFailed(_))));

    // An untrained network passes its own canary (it bundles what it predicts), but not
    // the service's: on the serving model's canary set it is far worse.
    let junk = untrained(&SpnConfig::new("cable", N), trajectory(1, 9, N).remove(0), 3, Device::Cpu).expect("untrained");
    let refused = registry.install(&junk.to_bytes().expect("b"));
    assert!(matches!(refused, Err(PredictorError::CanaryFailed(_))), "{refused:?}");

    assert_eq!(registry.active_model_id(), id_a);
    let p = handle.predict("cell-a", input).expect("still serving");
    assert_eq!(p.model_id, id_a);
    assert!(matches!(registry.rollback(), Err(PredictorError::NoPreviousModel)));
}

#[test]
fn a_package_is_judged_by_the_services_canary_set_not_by_what_it_says_of_itself() {
    let (a, _, pkg_a) = packages();
    // Claiming a tiny validation error gains nothing, and costs nothing: the same weights
    // measure the same on the service's set.
    let registry = ModelRegistry::start(a, compat(), Device::Cpu, no_warm_up()).expect("start");
    let mut modest = pkg_a.clone();
    modest.metadata.training.validation_mean_point_error_m /= 100.0;
    modest.metadata.producer = "another trainer".into();
    registry.install(&modest.to_bytes().expect("b")).expect("the same weights pass whatever they claim");
    // An untrained network that claims to be excellent is still refused.
    let mut junk = untrained(&SpnConfig::new("cable", N), trajectory(1, 9, N).remove(0), 3, Device::Cpu).expect("untrained");
    junk.metadata.training.validation_mean_point_error_m = 1e-9;
    assert!(matches!(registry.install(&junk.to_bytes().expect("b")), Err(PredictorError::CanaryFailed(_))));

    // A fixed bound from config: nothing passes a bound below every model's error.
    let strict = WorkerOptions { canary_limit: CanaryLimit::Fixed(1e-12), ..no_warm_up() };
    let registry = ModelRegistry::start(a, compat(), Device::Cpu, strict).expect("start");
    assert!(matches!(registry.install(&modest.to_bytes().expect("b")), Err(PredictorError::CanaryFailed(_))));
    // The transitions the service sees join the set, one in LIVE_CANARY_STRIDE, up to
    // LIVE_CANARY_SAMPLES; malformed ones never do.
    let registry = ModelRegistry::start(a, compat(), Device::Cpu, no_warm_up()).expect("start");
    assert_eq!(registry.canary_samples(), 1);
    let seen = trajectory(60, 11, N);
    let kept = seen.iter().filter(|s| registry.offer_canary((*s).clone())).count();
    assert_eq!(kept, 60usize.div_ceil(LIVE_CANARY_STRIDE as usize).min(LIVE_CANARY_SAMPLES));
    assert_eq!(registry.canary_samples(), 1 + kept);
    assert!(!registry.offer_canary(trajectory(1, 12, N + 1).remove(0)), "a sample of another N");
    registry.install(&modest.to_bytes().expect("b")).expect("the serving weights pass on the live set too");
    assert!(matches!(registry.install(&junk.to_bytes().expect("b")), Err(PredictorError::CanaryFailed(_))));
    // Extra canary samples are checked like any input.
    let wrong = WorkerOptions { canary_samples: trajectory(1, 4, N + 1), ..no_warm_up() };
    assert!(ModelRegistry::start(a, compat(), Device::Cpu, wrong).is_err());
    let bad_limit = WorkerOptions { canary_limit: CanaryLimit::RelativeToActive(f64::NAN), ..no_warm_up() };
    assert!(ModelRegistry::start(a, compat(), Device::Cpu, bad_limit).is_err());
}

#[test]
fn hot_swap_during_a_stream_of_1000_predictions_loses_none() {
    let (a, b, pkg_a) = packages();
    let registry = ModelRegistry::start(a, compat(), Device::Cpu, no_warm_up()).expect("start");
    let handle = registry.handle();
    let id_a = registry.active_model_id();
    let input = pkg_a.metadata.canary.sample.input.clone();
    // The stream makes 100 predictions, tells the test to swap, and goes on until it
    // has made 1000 and the swap is done.
    let (started_tx, started) = std::sync::mpsc::channel::<()>();
    let installed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stream = {
        let (handle, installed) = (handle.clone(), installed.clone());
        std::thread::spawn(move || {
            let mut ids = Vec::with_capacity(1000);
            let mut i = 0;
            while i < 1000 || !installed.load(std::sync::atomic::Ordering::SeqCst) {
                let p = handle.predict("cell-1", input.clone()).map_err(|e| format!("request {i}: {e}"))?;
                if p.points.len() != N || p.points.iter().flatten().any(|v| !v.is_finite()) {
                    return Err(format!("request {i}: bad output"));
                }
                ids.push(p.model_id);
                i += 1;
                if i == 100 {
                    let _ = started_tx.send(());
                }
            }
            Ok::<_, String>(ids)
        })
    };
    started.recv().expect("the stream made 100 predictions");
    let id_b = registry.install(b).expect("install b");
    installed.store(true, std::sync::atomic::Ordering::SeqCst);
    let ids = stream.join().expect("stream thread").expect("every prediction succeeds");
    assert!(ids.len() >= 1000);
    assert_ne!(id_a, id_b);
    let changes = ids.windows(2).filter(|w| w[0] != w[1]).count();
    assert_eq!(changes, 1, "the model id changes exactly once");
    assert_eq!(ids.first(), Some(&id_a));
    assert_eq!(ids.last(), Some(&id_b));

    // Rollback goes back to A, and again forward to B.
    assert_eq!(registry.rollback().expect("rollback"), id_a);
    assert_eq!(handle.active_model_id(), id_a);
    assert_eq!(registry.rollback().expect("roll forward"), id_b);
}

#[test]
fn latest_only_requests_skip_stale_ticks_per_cell() {
    let (a, _, pkg_a) = packages();
    let registry = ModelRegistry::start(a, compat(), Device::Cpu, no_warm_up()).expect("start");
    let handle = registry.handle();
    let input = pkg_a.metadata.canary.sample.input.clone();
    let tickets: Vec<Ticket> = (0..50).map(|_| handle.submit("busy", input.clone()).expect("submit")).collect();
    let other = handle.submit("quiet", input.clone()).expect("submit");
    let results: Vec<_> = tickets.into_iter().map(Ticket::wait).collect();
    let superseded = results.iter().filter(|r| matches!(r, Err(PredictorError::Superseded(_)))).count();
    let ok = results.iter().filter(|r| r.is_ok()).count();
    assert_eq!(ok + superseded, 50);
    assert!(superseded > 0, "a slow worker never backlogs");
    assert!(results.last().is_some_and(|r| r.is_ok()), "the newest request is always answered");
    assert!(other.wait().is_ok(), "another cell is not starved");
}

#[test]
fn batched_prediction_matches_single_predictions() {
    let (_, _, pkg_a) = packages();
    let p = Predictor::from_package(pkg_a, Device::Cpu).expect("load");
    let data = trajectory(5, 11, N);
    let inputs: Vec<PredictInput> = data.iter().map(|s| s.input.clone()).collect();
    let batch = p.predict_batch(&inputs).expect("batch");
    assert_eq!(batch.len(), 5);
    for (inp, out) in inputs.iter().zip(&batch) {
        let single = p.predict(inp).expect("single");
        for (x, y) in single.iter().flatten().zip(out.iter().flatten()) {
            assert!((x - y).abs() < 1e-5);
        }
    }
    let mut bad = inputs[0].clone();
    bad.c_k.pop();
    assert!(matches!(p.predict(&bad), Err(PredictorError::InvalidInput(_))));
    bad = inputs[0].clone();
    bad.u_k[1] = f64::NAN;
    assert!(matches!(p.predict(&bad), Err(PredictorError::InvalidInput(_))));
}

#[test]
fn linear_jacobian_recovers_a_linear_model_and_eval_scores_baselines() {
    // Points that move exactly by J u: the least-squares J_c must be exact.
    let j: Vec<[f64; 3]> = (0..N * 3).map(|i| [0.1 * (i % 5) as f64, -0.2, 0.05 * (i % 3) as f64]).collect();
    let mut data = Vec::new();
    let mut c: Vec<[f64; 3]> = (0..N).map(|i| [i as f64 * 0.01, 0.0, 0.0]).collect();
    for k in 0..60 {
        let u = [((k * 7) % 5) as f64 * 0.01 - 0.02, ((k * 3) % 7) as f64 * 0.01 - 0.03, ((k * 11) % 4) as f64 * 0.01 - 0.015];
        let next: Vec<[f64; 3]> = c
            .iter()
            .enumerate()
            .map(|(p, q)| {
                let mut q = *q;
                for a in 0..3 {
                    q[a] += (0..3).map(|b| j[3 * p + a][b] * u[b]).sum::<f64>();
                }
                q
            })
            .collect();
        data.push(Sample { input: PredictInput { c_k: c.clone(), r_k: [0.0; 3], u_k: u }, c_next: next.clone() });
        c = next;
    }
    let lin = LinearJacobian::fit(&data).expect("fit");
    for (r, row) in j.iter().enumerate() {
        for (c, value) in row.iter().enumerate() {
            assert!((lin.jacobian[(r, c)] - value).abs() < 1e-9);
        }
    }
    let (_, _, pkg_a) = packages();
    let p = Predictor::from_package(pkg_a, Device::Cpu).expect("load");
    let traj = trajectory(30, 12, N);
    let lin = LinearJacobian::fit(&trajectory(200, 13, N)).expect("fit");
    let report = evaluate(&p, &lin, &traj, &[1, 10], 5).expect("eval");
    assert_eq!(report.rows.len(), 2);
    let one = &report.rows[0];
    // One-step "no change" error is the mean step; longer horizons drift further.
    let step: f64 = traj.iter().step_by(5).map(dataset_step).sum::<f64>() / one.rollouts as f64;
    assert!((one.no_change_m - step).abs() < 1e-9);
    assert!(report.rows[1].no_change_m > one.no_change_m);
    assert!(one.linear_m < one.no_change_m, "J_c beats no change on a smooth model");
    assert!(report.markdown().contains("| 10 |"));
    assert!(evaluate(&p, &lin, &traj, &[31], 1).is_err());
}

fn dataset_step(s: &Sample) -> f64 {
    shapeservo_gpu_predictor::dataset::mean_point_error(&s.input.c_k, &s.c_next)
}

#[test]
fn pytorch_and_torchscript_agree_with_rust_on_the_same_weights() {
    let (_, _, trained) = packages();
    // The paper's head, trained, and the mixing head (its layout and flattening order).
    let mixed = untrained(&SpnConfig::with_arch("cable", N, Arch::Mixed), trajectory(1, 9, N).remove(0), 4, Device::Cpu)
        .expect("mixed");
    let dir = std::env::temp_dir().join(format!("spn-interop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    for pkg in [trained, &mixed] {
        let pkg_path = dir.join("model.spn");
        pkg.save(&pkg_path).expect("save");
        let p = Predictor::from_package(pkg, Device::Cpu).expect("load");
        let data = trajectory(4, 14, N);
        let inputs: Vec<&PredictInput> = data.iter().map(|s| &s.input).collect();
        let x = build_inputs(&inputs, &pkg.metadata.config, &pkg.metadata.normalisation, Device::Cpu).expect("in");
        let m_rust = p.raw_forward(&x);
        let in_path = dir.join("inputs.npz");
        Tensor::write_npz(&[("high", &x.high), ("mid", &x.mid), ("low", &x.low)], &in_path).expect("npz");

        let venv = std::env::var("VIRTUAL_ENV").unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv").into());
        let python = format!("{venv}/bin/python");
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/spn.py");
        let out_path = dir.join("out.npz");
        let ts_path = dir.join("model.pt");
        for args in [
            vec!["forward", pkg_path.to_str().expect("p"), in_path.to_str().expect("p"), out_path.to_str().expect("p")],
            vec!["export", pkg_path.to_str().expect("p"), ts_path.to_str().expect("p")],
        ] {
            let out = std::process::Command::new(&python).arg(script).args(&args).output().expect("run python");
            assert!(out.status.success(), "python {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        }
        let head = format!("{:?}", pkg.metadata.config.head);
        let m_py = Tensor::read_npz(&out_path).expect("read").into_iter().find(|(n, _)| n == "m").expect("m").1;
        let diff = (&m_py - &m_rust).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "{head}: PyTorch eager vs Rust: max |Δ| = {diff}");
        let module = tch::CModule::load(&ts_path).expect("torchscript");
        let m_ts = tch::no_grad(|| module.forward_ts(&[&x.high, &x.mid, &x.low])).expect("forward");
        let diff = (&m_ts - &m_rust).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "{head}: TorchScript vs Rust: max |Δ| = {diff}");
        assert!(m_rust.abs().max().double_value(&[]) > 1e-3, "{head}: the comparison is not between zeros");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The trainer binary end to end: babble in the sim, train briefly, write a package that
/// loads and predicts; it prints the held-out comparison, and a model that loses to "no
/// change" is written only with `--force`.
#[test]
fn the_trainer_writes_a_package_that_serves() {
    let out = std::env::temp_dir().join(format!("shapeservo-train-{}.spn", std::process::id()));
    let trainer = |extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_shapeservo-train"))
            .args(["--object", "cable", "--samples", "40", "--held-out", "12", "--batch-size", "16"])
            .args(extra)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("the trainer runs")
    };
    // Next to no training of the paper's network: it loses to "no change", and nothing is
    // written. (The default, a correction of the linear model, starts as that model.)
    let untrained = trainer(&["--arch", "paper", "--max-epochs", "1", "--learning-rate", "1e-12"]);
    let stderr = String::from_utf8_lossy(&untrained.stderr);
    assert!(!untrained.status.success(), "a model that loses to \"no change\" was accepted");
    assert!(stderr.contains("worse than \"no change\"") && stderr.contains("--force"), "{stderr}");
    assert!(!out.exists(), "the losing package was written");
    let forced = trainer(&["--max-epochs", "2", "--seconds", "3", "--force"]);
    assert!(forced.status.success(), "{}", String::from_utf8_lossy(&forced.stderr));
    let stdout = String::from_utf8_lossy(&forced.stdout);
    assert!(stdout.contains("linear J_c") && stdout.contains("validation split"), "{stdout}");
    assert_eq!(stdout.matches("rollouts of").count(), 3, "one held-out row per horizon: {stdout}");
    let package = shapeservo_gpu_predictor::ModelPackage::load(&out).expect("the package loads");
    assert_eq!(package.metadata.config.n_points, 64);
    let predictor = shapeservo_gpu_predictor::Predictor::from_package(&package, tch::Device::Cpu).expect("it serves");
    drop(predictor);
    // The cache: the same recipe twice trains once and writes the same package.
    let cache = std::env::temp_dir().join(format!("shapeservo-train-cache-{}", std::process::id()));
    let cache_arg = cache.to_str().expect("utf-8 path").to_owned();
    // Next to no steps, so that the model stays the linear one and beats "no change"
    // (only such a model is kept in the cache).
    let cached = |seed: &str| {
        let run = trainer(&["--max-epochs", "1", "--learning-rate", "1e-12", "--seed", seed, "--cache", &cache_arg]);
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        (String::from_utf8_lossy(&run.stdout).into_owned(), std::fs::read(&out).expect("written"))
    };
    let (first, first_bytes) = cached("5");
    let (second, second_bytes) = cached("5");
    let (other, other_bytes) = cached("6");
    assert!(!first.contains("reused"), "{first}");
    assert!(second.contains("reused the cached model"), "{second}");
    assert_eq!(first_bytes, second_bytes, "the cached package is not the one trained");
    assert!(!other.contains("reused") && other_bytes != first_bytes, "another seed reused the cache: {other}");
    let _ = std::fs::remove_dir_all(&cache);
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_shapeservo-train"))
        .args(["--object", "rope", "--out"])
        .arg(&out)
        .output()
        .expect("the trainer runs");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown object"));
    let _ = std::fs::remove_file(&out);
}

/// A correction of the linear model starts as that model: before any real step its head
/// is zero, and it predicts c̄_k + J_c·u_k with the J_c stored in its package.
#[test]
fn a_linear_base_model_starts_as_the_linear_model_and_carries_its_jacobian() {
    let data = trajectory(60, 4, N);
    let cfg = SpnConfig::with_arch("cable", N, Arch::Linear);
    assert_eq!(cfg.arch(), Some(Arch::Linear));
    let pkg = train(&data, &cfg, &TrainOptions { learning_rate: 1e-12, ..quick_options(1, 1) }).expect("train");
    let rows = pkg.metadata.linear_jacobian.clone().expect("the package holds J_c");
    assert_eq!(rows.len(), 3 * N);
    let jc = LinearJacobian::from_rows(&rows, N).expect("3N rows");
    let back = ModelPackage::from_bytes(&pkg.to_bytes().expect("bytes")).expect("parse");
    let p = Predictor::from_package(&back, Device::Cpu).expect("load");
    for s in &data[..10] {
        let gap = mean_point_error(&p.predict(&s.input).expect("predict"), &jc.predict(&s.input));
        assert!(gap < 1e-9, "{gap} m from the linear model");
    }
    let t = &pkg.metadata.training;
    let linear = t.validation_linear_error_m.expect("linear baseline");
    assert!((t.validation_mean_point_error_m - linear).abs() < 1e-9, "{} against {linear}", t.validation_mean_point_error_m);
    // The mixing head has the same outputs, B×N×3.
    let vs = nn::VarStore::new(Device::Cpu);
    let mixed = SpnNet::for_config(&vs.root(), &SpnConfig::with_arch("cable", N, Arch::Mixed));
    let inputs: Vec<&PredictInput> = data[..3].iter().map(|s| &s.input).collect();
    let x = build_inputs(&inputs, &cfg, &Normalisation::identity(), Device::Cpu).expect("inputs");
    assert_eq!(mixed.forward_t(&x.high, &x.mid, &x.low, false).size(), vec![3, N as i64, 3]);
    for arch in Arch::ALL {
        assert_eq!(arch.name().parse::<Arch>().expect("parses"), arch);
    }
    assert!("bigger".parse::<Arch>().expect_err("unknown").to_string().contains("linear-mixed"));
}

/// A package whose stored J_c (affine model) does not fit its model (wrong row count,
/// missing, NaN) is refused by the hot swap, and the old model keeps serving; a good one
/// is installed.
#[test]
fn a_package_whose_jacobian_does_not_fit_is_refused_while_the_old_model_serves() {
    let (a, _, pkg_a) = packages();
    let registry = ModelRegistry::start(a, compat(), Device::Cpu, no_warm_up()).expect("start");
    let id_a = registry.active_model_id();
    let good = train(&trajectory(60, 1, N), &SpnConfig::with_arch("cable", N, Arch::Linear), &quick_options(1, 1)).expect("train");
    let mut short = good.clone();
    short.metadata.linear_jacobian.as_mut().expect("J_c").truncate(3 * N - 3);
    let mut missing = good.clone();
    missing.metadata.linear_jacobian = None;
    let mut nan = good.clone();
    nan.metadata.linear_jacobian.as_mut().expect("J_c")[7][1] = f64::NAN;
    for (bad, what) in [(&short, "45 rows"), (&missing, "no J_c"), (&nan, "row 7")] {
        // A NaN does not survive JSON (it becomes null), so that one fails to parse as well.
        let error = registry.install(&bad.to_bytes().expect("bytes")).expect_err("a bad J_c was installed").to_string();
        assert!(error.contains("J_c") || error.contains("null"), "{what}: {error}");
        if what != "row 7" {
            assert!(error.contains(what), "{error}");
        }
        assert_eq!(registry.active_model_id(), id_a);
    }
    assert!(registry.handle().predict("cell-a", pkg_a.metadata.canary.sample.input.clone()).is_ok());
    // The same for the affine model of a model on the affine base.
    let affine = train(&trajectory(60, 1, N), &SpnConfig::with_arch("cable", N, Arch::Affine), &quick_options(1, 1)).expect("train");
    let mut missing = affine.clone();
    missing.metadata.affine_base = None;
    let mut short = affine.clone();
    short.metadata.affine_base.as_mut().expect("affine").state.truncate(3 * N - 1);
    for (bad, what) in [(&missing, "holds none"), (&short, "affine state term")] {
        let error = registry.install(&bad.to_bytes().expect("bytes")).expect_err("a bad affine model was installed").to_string();
        assert!(error.contains(what), "{what}: {error}");
        assert_eq!(registry.active_model_id(), id_a);
    }
    let installed = registry.install(&good.to_bytes().expect("bytes")).expect("a fitting J_c installs");
    assert_eq!(registry.active_model_id(), installed);
    let installed = registry.install(&affine.to_bytes().expect("bytes")).expect("a fitting affine model installs");
    assert_eq!(registry.active_model_id(), installed);
}

/// The affine model recovers an affine step exactly: Δc = J u + A (z − z̄) + b, with the
/// state term a pull of every point towards a rest shape (what the camera's noise, taken
/// away, looks like to a one-step model), on data whose state varies in every direction.
#[test]
fn the_affine_model_recovers_an_affine_step_and_a_model_on_it_starts_as_it() {
    let n = 8;
    let rest: Vec<[f64; 3]> = (0..n).map(|i| [0.01 * i as f64, 0.002 * (i % 3) as f64, -0.001 * i as f64]).collect();
    let mut state = 7u64;
    let mut rnd = move || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    let data: Vec<Sample> = (0..400)
        .map(|_| {
            let c: Vec<[f64; 3]> = rest.iter().map(|p| [p[0] + 0.01 * rnd(), p[1] + 0.01 * rnd(), p[2] + 0.01 * rnd()]).collect();
            let u = [0.01 * rnd(), 0.01 * rnd(), 0.01 * rnd()];
            let r = [0.1 * rnd(), 0.1 * rnd(), 0.1 * rnd()];
            let next = c
                .iter()
                .zip(&rest)
                .enumerate()
                .map(|(j, (p, q))| {
                    let w = 0.1 * (j + 1) as f64;
                    [p[0] + 0.1 * u[0] - 0.5 * (p[0] - q[0]), p[1] + w * u[1] - 0.3 * (p[1] - q[1]), p[2] + 0.2 * u[2] + 0.01 * r[0]]
                })
                .collect();
            Sample { input: PredictInput { c_k: c, r_k: r, u_k: u }, c_next: next }
        })
        .collect();
    let affine = AffineModel::fit(&data).expect("fit");
    let lin = LinearJacobian::fit(&data).expect("fit");
    let (held, _) = data.split_at(50);
    let mean = |f: &dyn Fn(&PredictInput) -> Vec<[f64; 3]>| held.iter().map(|s| mean_point_error(&f(&s.input), &s.c_next)).sum::<f64>() / held.len() as f64;
    let (e_affine, e_linear) = (mean(&|i| affine.predict(i)), mean(&|i| lin.predict(i)));
    // 1.2 % as built: the ridge (10⁻³ of the state's spread) shrinks the pull a little.
    assert!(e_affine < 0.02 * e_linear, "affine {e_affine} m, linear J_c {e_linear} m");
    assert!((affine.jacobian[(3 * 4 + 1, 1)] - 0.5).abs() < 1e-3, "{}", affine.jacobian[(13, 1)]);
    // Stored and read back, it predicts the same; wrong sizes and non-finite values are refused.
    let parts = affine.parts();
    let back = AffineModel::from_parts(&parts, n).expect("round trip");
    assert_eq!(back.predict(&held[0].input), affine.predict(&held[0].input));
    assert!(AffineModel::from_parts(&parts, n + 1).expect_err("another N").to_string().contains("rows"));
    let mut short = parts.clone();
    short.state[3].pop();
    assert!(AffineModel::from_parts(&short, n).expect_err("a short row").to_string().contains("rows of 27"));
    let mut nan = parts.clone();
    nan.offset[2] = f64::INFINITY;
    assert!(AffineModel::from_parts(&nan, n).expect_err("not finite").to_string().contains("affine"));
    let mut means = parts;
    means.state_mean.pop();
    assert!(AffineModel::from_parts(&means, n).expect_err("too few means").to_string().contains("state means"));
    // A model on the affine base starts as the affine model of its training split.
    let data = trajectory(60, 4, N);
    let cfg = SpnConfig::with_arch("cable", N, Arch::Affine);
    assert_eq!(cfg.arch(), Some(Arch::Affine));
    let pkg = train(&data, &cfg, &TrainOptions { learning_rate: 1e-12, ..quick_options(1, 1) }).expect("train");
    assert!(pkg.metadata.linear_jacobian.is_none());
    let stored = AffineModel::from_parts(pkg.metadata.affine_base.as_ref().expect("the package holds the affine model"), N).expect("fits N");
    let p = Predictor::from_package(&ModelPackage::from_bytes(&pkg.to_bytes().expect("bytes")).expect("parse"), Device::Cpu).expect("load");
    for s in &data[..10] {
        let gap = mean_point_error(&p.predict(&s.input).expect("predict"), &stored.predict(&s.input));
        assert!(gap < 1e-9, "{gap} m from the affine model");
    }
}

/// A recording of another object kind is refused, naming the first sample that does not fit.
#[test]
fn a_training_set_of_another_object_kind_is_refused_naming_the_sample() {
    let mut data = trajectory(40, 6, N);
    let first = data[23].input.c_k[0];
    *data[23].input.c_k.last_mut().expect("points") = first;
    let error = train(&data, &SpnConfig::new("cable", N), &quick_options(3, 1)).map(|_| ()).expect_err("a loop in a cable set").to_string();
    assert!(error.contains("sample 23:") && error.contains("closed"), "{error}");
    let error = train(&trajectory(40, 6, N), &SpnConfig::new("contour", N), &quick_options(3, 1))
        .map(|_| ())
        .expect_err("open curves as a contour")
        .to_string();
    assert!(error.contains("sample 0:") && error.contains("open"), "{error}");
}

/// Runs of consecutive transitions are found by their shapes, and the split by runs keeps
/// each side in order.
#[test]
fn rollouts_start_where_enough_transitions_follow_one_another() {
    let mut data = trajectory(30, 8, N);
    assert_eq!(rollout_starts(&data, 1).len(), 30);
    assert_eq!(rollout_starts(&data, 5), (0..26).collect::<Vec<_>>());
    // A sample that does not start where the one before ended breaks the run.
    data[10].input.c_k[3][0] += 1e-3;
    let starts = rollout_starts(&data, 5);
    assert!(!starts.contains(&6) && starts.contains(&5) && starts.contains(&10), "{starts:?}");
    let data = trajectory(100, 8, N);
    let (train_set, val) = split_in_runs(&data, 0.2, 3, 10).expect("split");
    assert_eq!((train_set.len(), val.len()), (80, 20));
    let at = |s: &Sample| data.iter().position(|d| d == s).expect("a sample of the set");
    let positions: Vec<usize> = val.iter().map(at).collect();
    assert!(positions.windows(2).all(|w| w[0] < w[1]), "in order: {positions:?}");
    for p in &positions {
        let run = p / 10 * 10;
        assert!((run..run + 10).all(|q| positions.contains(&q)), "run {run} split: {positions:?}");
    }
    assert!(split_in_runs(&data[..1], 0.2, 0, 10).is_err());
}

/// The rollout loss feeds each step's prediction back as the next step's shape: the
/// validation loss of the kept epoch equals a rollout of the packaged model through
/// `Predictor::predict` along every validation window, eq. (57) at each step. The network
/// is the paper's at its initial weights (a step too small to move them), whose output
/// depends on its input as much as a trained one's, so that a loss that fed the recorded
/// shapes back, or summed one-step errors, would differ from it.
#[test]
fn the_rollout_loss_is_that_of_the_models_own_rollouts() {
    const STEPS: usize = 4;
    let data = trajectory(200, 9, N);
    let options = TrainOptions { rollout_steps: STEPS, learning_rate: 1e-12, ..quick_options(2, 1) };
    let pkg = train(&data, &SpnConfig::new("cable", N), &options).expect("train");
    let t = &pkg.metadata.training;
    assert_eq!(t.rollout_steps, STEPS);
    let p = Predictor::from_package(&pkg, Device::Cpu).expect("load");
    let scale = pkg.metadata.normalisation.delta_scale;
    let (_, val) = split_in_runs(&data, 0.2, 2, 10 * STEPS).expect("split");
    let starts = rollout_starts(&val, STEPS);
    assert!(starts.len() > 10, "{} windows", starts.len());
    let (mut rollout, mut one_step) = (0.0, 0.0);
    for &i in &starts {
        let mut shape = val[i].input.c_k.clone();
        for s in &val[i..i + STEPS] {
            let input = PredictInput { c_k: shape, ..s.input.clone() };
            shape = p.predict(&input).expect("predict");
            rollout += frobenius(&shape, &s.c_next) / scale;
            one_step += frobenius(&p.predict(&s.input).expect("predict"), &s.c_next) / scale;
        }
    }
    let windows = (starts.len() * STEPS) as f64;
    let (rollout, one_step) = (rollout / windows, one_step / windows);
    let kept = t.validation_loss[t.best_epoch];
    // f32 against f64: 3e-8 apart here; fed the recorded shapes, 2e-4.
    assert!((kept - rollout).abs() < 2e-5 * rollout, "validation loss {kept}, the model's rollouts {rollout}");
    assert!((kept - one_step).abs() > 2e-2 * one_step, "one-step predictions give {one_step}, as much as the rollout");
}

/// With `recalibrate_batch_norm`, a package's batch-norm statistics are its own weights'
/// over the training split: the first layer's running mean and variance are those of its
/// convolution's output over every training sample and point (more samples than one
/// chunk of the re-estimate, so that the chunks are pooled), not the momentum average the
/// training's steps leave.
#[test]
fn recalibrated_batch_norm_statistics_are_the_training_splits() {
    let data = trajectory(600, 8, N);
    let cfg = SpnConfig::new("cable", N);
    let options = TrainOptions { recalibrate_batch_norm: true, ..quick_options(4, 2) };
    let pkg = train(&data, &cfg, &options).expect("train");
    let vs = nn::VarStore::new(Device::Cpu);
    let _net = SpnNet::for_config(&vs.root(), &cfg);
    decode_weights_into(&pkg.weights, &vs).expect("weights");
    let (train_set, _) = split(&data, options.validation_fraction, options.seed).expect("split");
    let inputs: Vec<&PredictInput> = train_set.iter().map(|s| &s.input).collect();
    let x = build_inputs(&inputs, &cfg, &pkg.metadata.normalisation, Device::Cpu).expect("inputs");
    let v = vs.variables();
    let out = x.high.conv1d(&v["high.conv0.weight"], Some(&v["high.conv0.bias"]), [1], [0], [1], 1);
    let mean = out.mean_dim([0i64, 2].as_slice(), false, Kind::Float);
    let var = out.var_dim([0i64, 2].as_slice(), true, false);
    let off = |a: &Tensor, b: &Tensor| {
        f64::try_from((a - b).abs().max()).expect("max") / f64::try_from(b.abs().max()).expect("scale")
    };
    let (mean_off, var_off) = (off(&v["high.bn0.running_mean"], &mean), off(&v["high.bn0.running_var"], &var));
    // The pooled variance is of the chunks' unbiased ones, 1/(256·16) high here.
    assert!(mean_off < 1e-4 && var_off < 1e-3, "running mean {mean_off:.2e}, variance {var_off:.2e} off the split's");
}

/// A rollout loss needs transitions in order; without them it is refused, saying why.
#[test]
fn a_rollout_loss_without_consecutive_transitions_is_refused() {
    let mut data = trajectory(120, 10, N);
    data.reverse();
    let options = TrainOptions { rollout_steps: 3, ..quick_options(1, 1) };
    let error = train(&data, &SpnConfig::with_arch("cable", N, Arch::Linear), &options).map(|_| ()).expect_err("no runs").to_string();
    assert!(error.contains("consecutive transitions"), "{error}");
    let error = train(&data, &SpnConfig::new("cable", N), &TrainOptions { rollout_steps: 0, ..quick_options(1, 1) })
        .map(|_| ())
        .expect_err("zero steps")
        .to_string();
    assert!(error.contains("rollout_steps 0"), "{error}");
}

/// ‖a − b‖ over every coordinate of every point (eq. (57) for one sample), m.
fn frobenius(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>()).sum::<f64>().sqrt()
}
