//! The lab's layout (deploy/README.md, "Three machines") on loopback, brought up with the
//! guide's own commands: logins from `make-credentials.sh`, the access-controlled router,
//! the robot edge and the planner (the robot PC), and the camera edge (the camera PC) as
//! separate processes started by `deploy/launch/*.sh`; a replay folder recorded with
//! `edge-camera --record`; `shapeservo doctor` until the cell is healthy; a target taught
//! with `target demonstrate` and sent with `target set --wait` until the planner has
//! converged on it. Then the faults a lab meets, one at a time, each of which the doctor
//! must catch while the rest of the cell still passes: a stalled key, a dead node (the
//! camera, restarted from the replay folder), a planner whose clock runs 0.5 s ahead
//! (libfaketime), and a router without access control.
//!
//! The GPU server's part: a model trained with `shapeservo train` (a small one, for time)
//! and served by `predictor.sh`, which the doctor must see live; then the predictor is
//! stopped, as a GPU-server reboot would, and the cell must stay healthy without it
//! (the planner's fallback stands in; the compose scenario covers predictions in use).
//!
//! The nodes are the workspace's binaries beside this test's (`scripts/test.sh` builds
//! them all before the tests run).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use shapeservo_sim::{ObjectKind, OccluderSchedule, Scenario};
use shapeservo_tests::routers::repo;
use shapeservo_tests::{KillOnDrop, free_port};

/// libfaketime's multi-threaded build, from Debian's `faketime` (scripts/setup.sh).
const FAKETIME: &str = "/usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1";

struct Lab {
    dir: PathBuf,
    bin: PathBuf,
    router: String,
    cell: String,
    logins: BTreeMap<String, Vec<(String, String)>>,
}

fn binaries() -> PathBuf {
    shapeservo_tests::workspace_binaries(&["shapeservo", "edge-robot", "edge-camera", "planner"])
}

/// `export NAME=VALUE` lines of a role's env file.
fn env_file(path: &Path) -> Vec<(String, String)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter_map(|l| l.trim().trim_start_matches("export ").split_once('='))
        .map(|(k, v)| (k.to_owned(), v.to_owned()))
        .collect()
}

impl Lab {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("shapeservo-layout-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // router-acl.json5 names its dictionary relative to the router's working directory.
        let security = dir.join("deploy/security");
        let made = Command::new(repo().join("deploy/security/make-credentials.sh")).arg(&security).output().unwrap();
        assert!(made.status.success(), "make-credentials.sh: {}", String::from_utf8_lossy(&made.stderr));
        let logins = ["camera", "robot", "planner", "predictor", "operator", "viewer"]
            .iter()
            .map(|role| ((*role).to_owned(), env_file(&security.join(format!("{role}.env")))))
            .collect();
        // The guide's clear-view sim: the robot edge and the camera edge on one scenario.
        let mut scenario = Scenario::default_for(ObjectKind::Cable);
        scenario.occluder.schedule = OccluderSchedule::Off;
        std::fs::write(dir.join("cable.json"), serde_json::to_string_pretty(&scenario).unwrap()).unwrap();
        // The camera edge's config for that scene (its colours and shape), as a lab keeps
        // its `cam.json`: a recording is made and replayed with the same one.
        let camera = shapeservo_edge_camera::node::NodeConfig::for_sim(&scenario);
        std::fs::write(dir.join("cam.json"), serde_json::to_string_pretty(&camera).unwrap()).unwrap();
        Self {
            bin: binaries(),
            router: format!("tcp/127.0.0.1:{}", free_port()),
            cell: format!("layout{}", std::process::id()),
            logins,
            dir,
        }
    }

    fn path(&self, name: &str) -> String {
        self.dir.join(name).to_string_lossy().into_owned()
    }

    /// Starts `deploy/launch/<script>` with `role`'s login, the environment the guide sets
    /// on a lab machine, and `env`; its output goes to `<log>.log`.
    fn launch(&self, script: &str, role: &str, log: &str, env: &[(&str, &str)], args: &[&str]) -> KillOnDrop {
        let out = std::fs::File::create(self.dir.join(format!("{log}.log"))).unwrap();
        let mut command = Command::new(repo().join("deploy/launch").join(script));
        command
            .current_dir(&self.dir)
            .env("SHAPESERVO_BIN", &self.bin)
            .env("SHAPESERVO_ROUTER", &self.router)
            .env("ROUTER_LISTEN", &self.router)
            .env("SHAPESERVO_CELL", &self.cell)
            .env("RUST_LOG", "info")
            .envs(self.logins[role].iter().map(|(k, v)| (k, v)))
            .envs(env.iter().copied())
            .args(args)
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out);
        KillOnDrop(command.spawn().unwrap_or_else(|e| panic!("{script}: {e}")))
    }

    /// The shipped router with logins and access control, or the same with its access
    /// control turned off (the logins still checked): a lab's likeliest slip.
    fn router(&self, access_control: bool) -> KillOnDrop {
        let shipped = repo().join("deploy/zenoh/router-acl.json5");
        let config = if access_control {
            shipped
        } else {
            let text = std::fs::read_to_string(&shipped).unwrap();
            let off = text.replacen("access_control: {\n    enabled: true,", "access_control: {\n    enabled: false,", 1);
            assert_ne!(off, text, "router-acl.json5 no longer turns access control on where this test expects");
            let path = self.dir.join("router-without-acl.json5");
            std::fs::write(&path, off).unwrap();
            path
        };
        self.launch("router.sh", "operator", "router", &[], &["--config", config.to_str().unwrap()])
    }

    fn camera(&self, source: &str, extra: &[&str]) -> KillOnDrop {
        let scenario = self.path("cable.json");
        let mut args = vec!["--scenario", scenario.as_str()];
        if source.starts_with("replay:") {
            args.clear();
        }
        args.extend_from_slice(extra);
        let config = self.path("cam.json");
        let env = if source.starts_with("replay:") { vec![("CAMERA_SOURCE", source), ("CAMERA_CONFIG", config.as_str())] } else { vec![("CAMERA_SOURCE", source)] };
        self.launch("camera.sh", "camera", "camera", &env, &args)
    }

    fn planner(&self, env: &[(&str, &str)]) -> KillOnDrop {
        let run_log = self.path("planner.jsonl");
        self.launch("planner.sh", "planner", "planner", &[&[("RUN_LOG", run_log.as_str())], env].concat(), &[])
    }

    /// `shapeservo ARGS` on this machine with `role`'s login, as a client of the router.
    fn shapeservo(&self, role: &str, args: &[&str]) -> std::process::Output {
        Command::new(self.bin.join("shapeservo"))
            .args(args)
            .args(["-e", &self.router, "--mode", "client", "--no-multicast-scouting", "--cell", &self.cell])
            .envs(self.logins[role].iter().map(|(k, v)| (k, v)))
            .output()
            .unwrap()
    }

    /// One `shapeservo doctor --json` with the viewer's login.
    fn doctor(&self) -> Report {
        let out = self.shapeservo("viewer", &["doctor", "--json", "--seconds", "2"]);
        let report: Value = serde_json::from_slice(&out.stdout)
            .unwrap_or_else(|e| panic!("doctor printed no report ({e}): {}", String::from_utf8_lossy(&out.stderr)));
        Report { json: report, exit_ok: out.status.success() }
    }

    /// Runs the doctor until `done` holds for its report, for at most `limit`.
    fn doctor_until(&self, what: &str, limit: Duration, done: impl Fn(&Report) -> bool) -> Report {
        let start = Instant::now();
        loop {
            let report = self.doctor();
            if done(&report) {
                println!("[layout] {what} after {:.1} s:\n{}", start.elapsed().as_secs_f64(), report.table());
                return report;
            }
            assert!(start.elapsed() < limit, "{what}: not within {limit:?}; last report:\n{}\n{}", report.table(), self.logs());
        }
    }

    fn logs(&self) -> String {
        ["router", "robot", "planner", "camera"]
            .iter()
            .map(|name| {
                let text = std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(15).collect();
                format!("--- {name}.log (last lines)\n{}", tail.into_iter().rev().collect::<Vec<_>>().join("\n"))
            })
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// What the doctor printed.
struct Report {
    json: Value,
    exit_ok: bool,
}

impl Report {
    fn checks(&self) -> impl Iterator<Item = (&str, &str, &str)> {
        self.json["checks"].as_array().into_iter().flatten().map(|c| {
            (c["check"].as_str().unwrap_or(""), c["verdict"].as_str().unwrap_or(""), c["figure"].as_str().unwrap_or(""))
        })
    }

    /// The verdict of the first check whose name starts with `name`.
    fn verdict(&self, name: &str) -> Option<&str> {
        self.checks().find(|(c, _, _)| c.starts_with(name)).map(|(_, v, _)| v)
    }

    fn failing(&self) -> Vec<&str> {
        self.checks().filter(|(_, v, _)| *v == "Fail").map(|(c, _, _)| c).collect()
    }

    fn healthy(&self) -> bool {
        self.exit_ok && self.failing().is_empty() && self.verdict("access control") == Some("Pass")
    }

    fn table(&self) -> String {
        self.checks().map(|(c, v, f)| format!("  {v:4}  {c}: {f}")).collect::<Vec<_>>().join("\n")
    }
}

#[test]
fn the_guides_layout_comes_up_converges_and_the_doctor_catches_each_fault() {
    let lab = Lab::new("guide");
    let mut router = lab.router(true);
    // The camera PC's first job: a replay folder from its camera (here the camera edge's
    // own sim), made while the rest of the cell is not up yet, in a cell of its own.
    let recorder = Command::new(repo().join("deploy/launch/camera.sh"))
        .env("SHAPESERVO_BIN", &lab.bin)
        .env("SHAPESERVO_ROUTER", &lab.router)
        .env("SHAPESERVO_CELL", format!("{}-recording", lab.cell))
        .env("CAMERA_SOURCE", "sim")
        .env("CAMERA_CONFIG", lab.path("cam.json"))
        .envs(lab.logins["camera"].iter().map(|(k, v)| (k, v)))
        .args(["--scenario", &lab.path("cable.json"), "--record", &lab.path("replay"), "--frames", "20"])
        .output()
        .unwrap();
    assert!(recorder.status.success(), "recording a replay folder: {}", String::from_utf8_lossy(&recorder.stderr));
    let recorded = std::fs::read_dir(lab.dir.join("replay")).unwrap().filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "json")).count();
    assert_eq!(recorded, 20, "frames in the replay folder");

    let scenario = lab.path("cable.json");
    let _robot = lab.launch("robot.sh", "robot", "robot", &[], &["--scenario", scenario.as_str()]);
    let mut planner = lab.planner(&[]);
    let mut camera = lab.camera("remote-sim", &[]);
    lab.doctor_until("the cell healthy", Duration::from_secs(90), Report::healthy);

    // The GPU server: the guide's training step, then its launch script.
    let model = lab.path("cable.spn");
    let trained = Command::new(lab.bin.join("shapeservo"))
        .args(["train", "--object", "cable", "--samples", "300", "--seconds", "5", "--force", "--out", &model])
        .output()
        .unwrap();
    assert!(trained.status.success(), "shapeservo train: {}", String::from_utf8_lossy(&trained.stderr));
    let predictor = lab.launch("predictor.sh", "predictor", "predictor", &[("MODEL", model.as_str())], &[]);
    let served = lab.doctor_until("the predictor live", Duration::from_secs(60), |r| r.healthy() && r.verdict("node predictor") == Some("Pass"));
    println!("[layout] with the predictor:\n{}", served.table());

    // The first task, as the guide's last step.
    let target = lab.path("target.json");
    let taught = Command::new(lab.bin.join("shapeservo")).args(["target", "demonstrate", "--scenario", &scenario, "-o", &target]).output().unwrap();
    assert!(taught.status.success(), "target demonstrate: {}", String::from_utf8_lossy(&taught.stderr));
    let task = lab.shapeservo("operator", &["target", "set", &target, "--wait", "150"]);
    let said = String::from_utf8_lossy(&task.stdout).into_owned();
    assert!(task.status.success(), "target set --wait: {said}{}\n{}", String::from_utf8_lossy(&task.stderr), lab.logs());
    println!("[layout] first task: {said}");
    assert!(said.contains("converged after"), "{said}");

    // A GPU-server reboot: the predictor gone, the rest of the cell still healthy.
    drop(predictor);
    lab.doctor_until("the cell healthy without its predictor", Duration::from_secs(30), |r| r.healthy() && r.verdict("node predictor").is_none());

    // A stalled key: the camera process frozen, its session (and token) still there.
    let pid = camera.0.id().to_string();
    assert!(Command::new("kill").args(["-STOP", &pid]).status().unwrap().success());
    let stalled = lab.doctor();
    assert!(Command::new("kill").args(["-CONT", &pid]).status().unwrap().success());
    println!("[layout] camera stopped:\n{}", stalled.table());
    assert!(!stalled.exit_ok, "the doctor passed a cell whose camera is frozen");
    assert!(
        stalled.failing().iter().any(|c| c.starts_with("rate") && c.contains("observation")),
        "the stalled observations were not failed:\n{}",
        stalled.table()
    );
    assert_eq!(stalled.verdict("node camera"), Some("Pass"), "a frozen camera is stalled, not gone:\n{}", stalled.table());
    lab.doctor_until("the camera resumed", Duration::from_secs(60), Report::healthy);

    // A dead node: the camera killed; then started again from the replay folder.
    drop(camera);
    let dead = lab.doctor_until("the camera gone", Duration::from_secs(30), |r| r.verdict("node camera") == Some("Fail"));
    assert!(!dead.exit_ok);
    assert_eq!(dead.verdict("node robot"), Some("Pass"), "{}", dead.table());
    let replay = format!("replay:{}", lab.path("replay"));
    camera = lab.camera(&replay, &["--loop"]);
    let back = lab.doctor_until("the camera back from the replay folder", Duration::from_secs(60), Report::healthy);
    assert_eq!(back.verdict("camera camera"), Some("Pass"), "{}", back.table());

    // A clock skew of 0.5 s: the planner restarted with its clock half a second ahead.
    assert!(Path::new(FAKETIME).exists(), "no {FAKETIME}: scripts/setup.sh installs Debian's faketime");
    drop(planner);
    planner = lab.planner(&[("LD_PRELOAD", FAKETIME), ("FAKETIME", "+0.5"), ("FAKETIME_DONT_FAKE_MONOTONIC", "1")]);
    let skewed = lab.doctor_until("the planner's clock 0.5 s ahead", Duration::from_secs(60), |r| {
        r.checks().any(|(c, v, _)| c == "clock of planner" && v == "Warn") && r.failing().is_empty()
    });
    let figure = skewed.checks().find(|(c, _, _)| *c == "clock of planner").map(|(_, _, f)| f.to_owned()).unwrap();
    let offset_ms: f64 = figure.rsplit(' ').nth(1).unwrap().parse().unwrap();
    assert!((-600.0..-400.0).contains(&offset_ms), "{figure}");
    assert!(skewed.exit_ok, "a skewed clock is a warning, not a failure:\n{}", skewed.table());

    // A router without access control, in place of the shipped one.
    drop(router);
    router = lab.router(false);
    let open = lab.doctor_until("the router without access control", Duration::from_secs(60), |r| {
        r.verdict("access control") == Some("Fail") && ["node camera", "node robot", "node planner"].iter().all(|n| r.verdict(n) == Some("Pass"))
    });
    assert!(!open.exit_ok);
    drop((router, planner, camera));
    std::fs::remove_dir_all(&lab.dir).ok();
}
