//! `shapeservo train`: `shapeservo-train`, run beside this command, with one addition:
//! `--data` may name a cell's MCAP recording, whose transitions are extracted here
//! (`shapeservo_deploy::dataset`) and handed on as the trainer's JSON data set.

use std::ffi::OsString;
use std::path::PathBuf;

use anyhow::Context;

use super::beside::run_beside;

/// The options this command takes out of the trainer's arguments when `--data` is a
/// recording: which camera and robot of it to use.
const RECORDING_OPTIONS: [&str; 2] = ["--camera", "--robot"];

/// The value of `--data` (as `--data X` or `--data=X`), the index of the flag, and
/// whether the value is joined to it.
fn data_argument(args: &[OsString]) -> Option<(usize, PathBuf, bool)> {
    for (i, a) in args.iter().enumerate() {
        let a = a.to_string_lossy();
        if a == "--data" {
            return args.get(i + 1).map(|v| (i, PathBuf::from(v), false));
        }
        if let Some(v) = a.strip_prefix("--data=") {
            return Some((i, PathBuf::from(v), true));
        }
    }
    None
}

/// `args` without `--camera X` and `--robot X`, and those values.
fn take_recording_options(args: &[OsString]) -> anyhow::Result<(Vec<OsString>, Option<String>, Option<String>)> {
    let (mut rest, mut camera, mut robot) = (Vec::new(), None, None);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let text = a.to_string_lossy();
        match RECORDING_OPTIONS.iter().position(|o| *o == text) {
            Some(which) => {
                let value = it.next().with_context(|| format!("{text} needs a value"))?.to_string_lossy().into_owned();
                *(if which == 0 { &mut camera } else { &mut robot }) = Some(value);
            }
            None => rest.push(a.clone()),
        }
    }
    Ok((rest, camera, robot))
}

pub(crate) fn train(args: &[OsString]) -> anyhow::Result<()> {
    let Some((_, path, _)) = data_argument(args) else {
        return run_beside("shapeservo-train", "shapeservo-gpu-predictor", args);
    };
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    if !shapeservo_deploy::dataset::is_mcap(&bytes) {
        return run_beside("shapeservo-train", "shapeservo-gpu-predictor", args);
    }
    let (mut rest, camera, robot) = take_recording_options(args)?;
    let recorded = shapeservo_deploy::record::read_recording(&bytes).with_context(|| format!("reading {}", path.display()))?;
    let extracted = shapeservo_deploy::dataset::transitions(&recorded, camera.as_deref(), robot.as_deref())
        .with_context(|| path.display().to_string())?;
    eprintln!(
        "{}: {} observations ({} measured in full), {} robot states: {} transitions ({} pairs without motion left out)",
        path.display(),
        extracted.observations,
        extracted.clear_observations,
        extracted.robot_states,
        extracted.samples.len(),
        extracted.pairs_without_motion
    );
    let json = std::env::temp_dir().join(format!("shapeservo-train-{}.json", std::process::id()));
    std::fs::write(&json, serde_json::to_vec(&extracted.samples)?).with_context(|| format!("writing {}", json.display()))?;
    // `--data` is looked up again: taking the recording's options out may have moved it.
    let (at, _, joined) = data_argument(&rest).context("--data went missing")?;
    if joined {
        rest[at] = OsString::from(format!("--data={}", json.display()));
    } else {
        rest[at + 1] = json.clone().into_os_string();
    }
    let result = run_beside("shapeservo-train", "shapeservo-gpu-predictor", &rest);
    let _ = std::fs::remove_file(&json);
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn os(args: &[&str]) -> Vec<OsString> {
        args.iter().map(OsString::from).collect()
    }

    #[test]
    fn the_data_argument_and_the_recordings_options_are_found_either_way_they_are_written() {
        assert_eq!(data_argument(&os(&["--object", "cable", "--data", "run.mcap"])), Some((2, PathBuf::from("run.mcap"), false)));
        assert_eq!(data_argument(&os(&["--data=run.mcap"])), Some((0, PathBuf::from("run.mcap"), true)));
        assert_eq!(data_argument(&os(&["--object", "cable"])), None);
        let (rest, camera, robot) = take_recording_options(&os(&["--camera", "d455", "--data", "r.mcap", "--robot", "ur5"])).unwrap();
        assert_eq!((rest, camera.as_deref(), robot.as_deref()), (os(&["--data", "r.mcap"]), Some("d455"), Some("ur5")));
        assert!(take_recording_options(&os(&["--camera"])).is_err());
    }
}
