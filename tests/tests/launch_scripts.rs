//! The lab's scripts: `deploy/launch/*.sh` turn their environment into each node's flags
//! and need only their own binary, and `scripts/setup-role.sh` builds each machine's share,
//! the robot PC's without libtorch.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

use shapeservo_tests::routers::repo;

/// A folder of stand-in binaries that write the arguments they were started with.
fn stand_ins(name: &str, binaries: &[&str]) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("shapeservo-launch-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let args = dir.join("args");
    for b in binaries {
        let path = dir.join(b);
        std::fs::write(&path, format!("#!/bin/sh\nprintf '%s\\n' \"$0\" \"$@\" > '{}'\n", args.display())).unwrap();
        std::fs::set_permissions(&path, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    }
    (dir, args)
}

fn launch(script: &str, bin: &Path, env: &[(&str, &str)], args: &[&str]) -> std::process::Output {
    let mut command = Command::new(repo().join("deploy/launch").join(script));
    command.env_clear().env("PATH", std::env::var("PATH").unwrap()).env("SHAPESERVO_BIN", bin).args(args);
    for (k, v) in env {
        command.env(k, v);
    }
    command.output().unwrap()
}

fn started_with(args: &Path) -> Vec<String> {
    std::fs::read_to_string(args).unwrap().lines().skip(1).map(str::to_owned).collect()
}

#[test]
fn the_camera_script_takes_its_source_by_flag_or_environment() {
    let (bin, args) = stand_ins("camera", &["edge-camera"]);
    // (environment, arguments, what the node must be started with)
    type Case<'a> = (&'a [(&'a str, &'a str)], &'a [&'a str], &'a [&'a str]);
    let cases: [Case; 5] = [
        (&[], &[], &["--source", "remote-sim"]),
        (&[("CAMERA_SOURCE", "replay:/data/run1")], &[], &["--source", "replay", "--replay", "/data/run1"]),
        (&[("CAMERA_CONFIG", "/etc/cam.json")], &["--source", "realsense:123456"], &["--source", "realsense", "--serial", "123456", "--node-config", "/etc/cam.json"]),
        (
            &[("CAMERA_CONFIG", "/etc/cam.json"), ("REALSENSE_CONFIG", "/etc/d455.json"), ("CAMERA_SOURCE", "realsense")],
            &[],
            &["--source", "realsense", "--node-config", "/etc/cam.json", "--realsense-config", "/etc/d455.json"],
        ),
        (&[("SHAPESERVO_ROUTER", "tcp/10.0.0.1:7447"), ("SHAPESERVO_CELL", "lab2")], &["--fps", "15"], &["-e", "tcp/10.0.0.1:7447", "--no-multicast-scouting", "--cell", "lab2", "--fps", "15"]),
    ];
    for (env, extra, expected) in cases {
        let out = launch("camera.sh", &bin, env, extra);
        assert!(out.status.success(), "{env:?} {extra:?}: {}", String::from_utf8_lossy(&out.stderr));
        let got = started_with(&args).join(" ");
        assert!(got.contains(&expected.join(" ")), "{env:?} {extra:?}: started with {got}");
    }
    // A RealSense without the cell's config, or a source that is not one: refused.
    let out = launch("camera.sh", &bin, &[("CAMERA_SOURCE", "realsense")], &[]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("CAMERA_CONFIG"));
    let out = launch("camera.sh", &bin, &[("CAMERA_SOURCE", "sim"), ("REALSENSE_CONFIG", "/etc/d455.json")], &[]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("REALSENSE_CONFIG is for"));
    let out = launch("camera.sh", &bin, &[("CAMERA_SOURCE", "webcam")], &[]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("expected remote-sim"));
    std::fs::remove_dir_all(&bin).ok();
}

#[test]
fn each_script_needs_only_its_own_binary() {
    // A robot PC: the robot edge and the planner, no predictor, no camera.
    let (bin, args) = stand_ins("robot-pc", &["edge-robot", "planner"]);
    let out = launch("robot.sh", &bin, &[("ROBOT_CONFIG", "/etc/ur.json")], &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(started_with(&args).join(" ").contains("--node-config /etc/ur.json"));
    let out = launch("planner.sh", &bin, &[("RUN_LOG", &bin.join("log/planner.jsonl").to_string_lossy())], &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = launch("camera.sh", &bin, &[], &[]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("scripts/setup-role.sh camera"), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::remove_dir_all(&bin).ok();
}

#[test]
fn the_robot_role_builds_no_libtorch_and_the_predictor_role_does() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    // What the robot role builds (scripts/setup-role.sh robot --dry-run), and whether its
    // packages depend on libtorch's bindings, from the lock file alone.
    let plan = Command::new(repo().join("scripts/setup-role.sh")).args(["robot", "--dry-run"]).output().unwrap();
    assert!(plan.status.success(), "{}", String::from_utf8_lossy(&plan.stderr));
    let plan = String::from_utf8_lossy(&plan.stdout);
    let packages: Vec<&str> = plan.lines().filter_map(|l| l.split(" -p ").nth(1)).filter_map(|p| p.split_whitespace().next()).collect();
    assert_eq!(packages, ["shapeservo-edge-robot", "shapeservo-planner", "shapeservo"], "{plan}");
    let tree = |packages: &[&str]| {
        let mut command = Command::new(&cargo);
        command.current_dir(repo()).args(["tree", "--offline", "--locked", "-e", "normal", "-i", "torch-sys"]);
        for p in packages {
            command.args(["-p", p]);
        }
        command.output().unwrap()
    };
    let robot = tree(&packages);
    assert!(
        !robot.status.success() && String::from_utf8_lossy(&robot.stderr).contains("did not match any packages"),
        "the robot role depends on libtorch: {}",
        String::from_utf8_lossy(&robot.stdout)
    );
    let predictor = tree(&["shapeservo-gpu-predictor"]);
    assert!(predictor.status.success() && String::from_utf8_lossy(&predictor.stdout).contains("torch-sys"));
    // The camera role builds the RealSense source.
    let plan = Command::new(repo().join("scripts/setup-role.sh")).args(["camera", "--dry-run"]).output().unwrap();
    assert!(String::from_utf8_lossy(&plan.stdout).contains("--bin edge-camera --features realsense"));
    let bad = Command::new(repo().join("scripts/setup-role.sh")).arg("gpu").output().unwrap();
    assert_eq!(bad.status.code(), Some(2));
}

#[test]
fn every_role_has_a_systemd_unit_that_starts_its_launch_script_with_its_own_login() {
    for role in ["router", "robot", "planner", "camera", "predictor"] {
        let path = repo().join(format!("deploy/systemd/shapeservo-{role}.service"));
        let unit = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let value = |key: &str| {
            unit.lines().find_map(|l| l.strip_prefix(key).and_then(|r| r.strip_prefix('='))).unwrap_or_else(|| panic!("{role}: no {key}"))
        };
        let exec = value("ExecStart");
        let script = exec.split(' ').next().unwrap().strip_prefix("/opt/shapeservo/").unwrap();
        assert_eq!(script, format!("deploy/launch/{role}.sh"), "{role}'s unit starts {exec}");
        assert!(repo().join(script).exists());
        // Every further argument that is a file of the checkout exists in it.
        for arg in exec.split(' ').skip(1).filter_map(|a| a.strip_prefix("/opt/shapeservo/")) {
            assert!(repo().join(arg).exists(), "{role}'s unit names {arg}, which the repository lacks");
        }
        // The router has no login of its own: its variables are optional.
        let env = if role == "router" { "-/etc/shapeservo/router.env".to_owned() } else { format!("/etc/shapeservo/{role}.env") };
        assert_eq!(value("EnvironmentFile"), env);
        assert_eq!(value("KillSignal"), "SIGINT", "{role}: the nodes stop cleanly on Ctrl-C");
        assert!(unit.contains("[Install]") && unit.contains("WantedBy=multi-user.target"), "{role}: not enabled at boot");
    }
}
