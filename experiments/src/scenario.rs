//! Scenario files: what one closed-loop experiment runs.
//!
//! A scenario is JSON with every field named; an unknown field is an error, so a typo
//! never silently falls back to a default. Example (`experiments/scenarios/exp1-cm3.json`):
//!
//! ```json
//! {
//!   "name": "exp1-cm3",
//!   "object": "cable",
//!   "method": "cm3",
//!   "seed": 1,
//!   "target_offset_m": [-0.04, 0.03, -0.03],
//!   "occluder": { "start_tick": 5, "end_tick": 60 },
//!   "fill": "spn",
//!   "max_ticks": 400
//! }
//! ```

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use shapeservo_planner::config::{EstimatorConfig, IemConfig, MpcConfig, RtmConfig, UkfConfig};
use shapeservo_sim::{ObjectKind, ObjectParams, Scenario as SimScenario};
pub use shapeservo_cell::OccluderSchedule;

/// The four compared methods of §VII-F.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// CM1: the interaction-matrix estimator (IEM) with a one-step saturated controller
    /// and no workspace constraint.
    Cm1,
    /// CM2: the UKF Jacobian estimator with the same one-step saturated controller.
    Cm2,
    /// CM3: RTM (η = 10) with the MPC of §VI, h = 5, saturation and workspace rows.
    Cm3,
    /// CM4: RTM (η = 10) with the MPC, h = 15.
    Cm4,
}

impl Method {
    pub const ALL: [Method; 4] = [Method::Cm1, Method::Cm2, Method::Cm3, Method::Cm4];

    /// "CM1" … "CM4".
    pub fn label(self) -> &'static str {
        match self {
            Method::Cm1 => "CM1",
            Method::Cm2 => "CM2",
            Method::Cm3 => "CM3",
            Method::Cm4 => "CM4",
        }
    }

    /// What the label stands for.
    pub fn description(self) -> &'static str {
        match self {
            Method::Cm1 => "IEM + one-step saturated control",
            Method::Cm2 => "UKF + one-step saturated control",
            Method::Cm3 => "RTM + MPC h=5",
            Method::Cm4 => "RTM + MPC h=15",
        }
    }

    /// The estimator the method runs.
    pub fn estimator(self) -> EstimatorConfig {
        match self {
            Method::Cm1 => EstimatorConfig::Iem(Self::iem_regularised()),
            Method::Cm2 => EstimatorConfig::Ukf(UkfConfig::default()),
            // An iteration bound only, so that no result depends on the machine's load.
            Method::Cm3 | Method::Cm4 => {
                EstimatorConfig::Rtm(RtmConfig { window: 10, max_solve_time_s: None, ..RtmConfig::default() })
            }
        }
    }

    /// CM1's estimator: the windowed least squares of IEM with a ridge towards its previous
    /// estimate (λ = 1 in units of a 1 mm step), so that the directions a window does not
    /// excite keep their estimate instead of going to zero. The plain estimator
    /// (`IemConfig::default()`) is singular on every servo run here (Q3 at its cap).
    pub fn iem_regularised() -> IemConfig {
        IemConfig { regularisation: 1.0, ..IemConfig::default() }
    }

    /// Horizon h of the controller. CM1 and CM2 are the baselines' velocity laws: one
    /// step of eq. (43) with saturation only is the damped least-squares step
    /// u = argmin ‖s_k + Ĵu·Δt − s*‖² + w‖u‖², clipped to the saturation box.
    pub fn horizon(self) -> usize {
        match self {
            Method::Cm1 | Method::Cm2 => 1,
            Method::Cm3 => 5,
            Method::Cm4 => 15,
        }
    }

    /// Whether the controller holds the workspace rows of eqs. (40)–(42).
    pub fn constrains_workspace(self) -> bool {
        matches!(self, Method::Cm3 | Method::Cm4)
    }

    /// The method's MPC settings inside `workspace` (if it honours one).
    pub fn mpc(self, workspace: &shapeservo_planner::config::WorkspaceBounds) -> MpcConfig {
        MpcConfig {
            horizon: self.horizon(),
            workspace: self.constrains_workspace().then(|| workspace.clone()),
            // An iteration bound only, so that no result depends on the machine's load.
            solver_time_limit_s: None,
            ..MpcConfig::default()
        }
    }
}

impl std::str::FromStr for Method {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "cm1" => Ok(Method::Cm1),
            "cm2" => Ok(Method::Cm2),
            "cm3" => Ok(Method::Cm3),
            "cm4" => Ok(Method::Cm4),
            _ => anyhow::bail!("unknown method {s:?}: cm1, cm2, cm3 or cm4"),
        }
    }
}

/// The object of the task. Each maps to the sim's default object and Table 3's features.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Object {
    /// Exp1: a cable, centerline features.
    Cable,
    /// Exp2: a closed loop, contour features.
    Loop,
    /// Exp3: an elastic sheet, surface features.
    Sheet,
    /// Exp4: a rigid plate, positioning with rigid features.
    Plate,
}

impl Object {
    pub const ALL: [Object; 4] = [Object::Cable, Object::Loop, Object::Sheet, Object::Plate];

    pub fn name(self) -> &'static str {
        match self {
            Object::Cable => "cable",
            Object::Loop => "loop",
            Object::Sheet => "sheet",
            Object::Plate => "plate",
        }
    }

    /// The paper's experiment this object stands for.
    pub fn experiment(self) -> &'static str {
        match self {
            Object::Cable => "Exp1 / centerline",
            Object::Loop => "Exp2 / contour",
            Object::Sheet => "Exp3 / surface",
            Object::Plate => "Exp4 / rigid plate",
        }
    }

    pub fn sim_kind(self) -> ObjectKind {
        match self {
            Object::Cable => ObjectKind::Cable,
            Object::Loop => ObjectKind::Loop,
            Object::Sheet => ObjectKind::Sheet,
            Object::Plate => ObjectKind::Plate,
        }
    }

    /// N of c̄ (§VII-C: 64 for curves, 32 for surfaces).
    pub fn num_points(self) -> usize {
        match self {
            Object::Cable | Object::Loop => 64,
            Object::Sheet | Object::Plate => 32,
        }
    }

    /// The default demonstration offset of the gripper for this object, m. Each is
    /// reachable and keeps the object in view.
    pub fn default_target_offset_m(self) -> [f64; 3] {
        match self {
            Object::Cable => [-0.04, 0.03, -0.03],
            Object::Loop => [0.03, 0.02, -0.03],
            Object::Sheet => [-0.03, 0.02, 0.03],
            Object::Plate => [0.04, 0.02, 0.03],
        }
    }
}

/// What fills the points the occluder hides.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Fill {
    /// The SPN (§IV) predicts ĉ_{k+1} from c̄_k, r_k and u_k every tick.
    #[default]
    Spn,
    /// The linear baseline c̄_k + J_c·u_k, J_c fitted on the same babbling data.
    Linear,
    /// No predictor: the camera holds the last shape and the planner dead-reckons.
    Hold,
    /// The next frame's clear view itself (`shapeservo_cell::Truth`): no predictor can do
    /// better, so its fill error is the fusion's own.
    Truth,
}

impl Fill {
    pub const ALL: [Fill; 4] = [Fill::Spn, Fill::Linear, Fill::Hold, Fill::Truth];

    pub fn name(self) -> &'static str {
        match self {
            Fill::Spn => "spn",
            Fill::Linear => "linear",
            Fill::Hold => "hold",
            Fill::Truth => "truth",
        }
    }
}

impl std::str::FromStr for Fill {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> anyhow::Result<Self> {
        Fill::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| anyhow::anyhow!("unknown fill {s:?}: spn, linear, hold or truth"))
    }
}

/// One closed-loop experiment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentScenario {
    /// Free-form name; also the name of its output folder.
    pub name: String,
    pub object: Object,
    pub method: Method,
    /// Seed of the depth noise and of the occluder's phase. The fills' training data are
    /// drawn with their own ([`crate::fill::TRAINING_NOISE_SEED`]), so that every seed
    /// fills with the same model.
    #[serde(default)]
    pub seed: u64,
    /// Multiplies the object's stretching and bending stiffness (1 = the sim's default).
    #[serde(default = "one")]
    pub stiffness_scale: f64,
    /// Multiplies the cable's length or the loop's circumference (1 = default).
    #[serde(default = "one")]
    pub size_scale: f64,
    /// The demonstration: the target shape is the one seen after moving the gripper by
    /// this much from the start. Absent: the object's default.
    #[serde(default)]
    pub target_offset_m: Option<[f64; 3]>,
    /// The task's workspace box is the box spanned by the start and the target, grown by
    /// this much on every side, m.
    #[serde(default = "default_workspace_margin")]
    pub workspace_margin_m: f64,
    /// The moving occluder; null for a clear view.
    #[serde(default = "default_occluder")]
    pub occluder: Option<OccluderSchedule>,
    #[serde(default)]
    pub fill: Fill,
    /// An SPN package to fill with; absent: one is trained on sim babbling (and cached).
    #[serde(default)]
    pub model: Option<PathBuf>,
    /// Servo-tick budget.
    #[serde(default = "default_max_ticks")]
    pub max_ticks: u64,
    /// Done when ‖s* − s_k‖ falls below this fraction of ‖s* − s_0‖.
    #[serde(default = "default_threshold_fraction")]
    pub threshold_fraction: f64,
    /// A full sim scenario file to use instead of the object's default (the stiffness and
    /// size scales still apply).
    #[serde(default)]
    pub sim: Option<PathBuf>,
    /// The controller's saturation per axis, m/s, when it differs from the paper's 0.01.
    /// The robot edge's governor keeps the paper's limit whatever this says, so a larger
    /// value shows the governor clamping the commands.
    #[serde(default)]
    pub controller_saturation_mps: Option<f64>,
    /// The camera edge shifts filled points by the seen points' offsets from the prior, so
    /// that the filled part joins the seen one (`NearestPointRegistrar::correct_hidden`);
    /// false fills them with the prior as it is.
    #[serde(default = "yes")]
    pub boundary_correction: bool,
    /// For which shapes a predicted prior is shifted too, not only a held one: `none`,
    /// `surfaces` or `all` (`NearestPointRegistrar::correct_predictions`; absent: the
    /// camera edge's default).
    #[serde(default)]
    pub correct_predictions: Option<shapeservo_edge_camera::PredictionShift>,
    /// With the correction on, fade it over this length from the seen points, m
    /// (`NearestPointRegistrar::correction_length_m`; absent: the camera edge's default).
    #[serde(default)]
    pub boundary_correction_length_m: Option<f64>,
    /// Resample fused centerlines and contours along their length
    /// (`FusionConfig::resample_fused`; absent: the camera edge's default).
    #[serde(default)]
    pub resample_fused: Option<bool>,
    /// Resample fused curves to the length last seen in full
    /// (`FusionConfig::keep_length`; absent: the camera edge's default).
    #[serde(default)]
    pub keep_length: Option<bool>,
    /// Begin (end) fused curves where their own ends were seen
    /// (`FusionConfig::anchor_seen_ends`; absent: the camera edge's default).
    #[serde(default)]
    pub anchor_seen_ends: Option<bool>,
}

fn yes() -> bool {
    true
}

fn one() -> f64 {
    1.0
}
fn default_workspace_margin() -> f64 {
    0.01
}
fn default_occluder() -> Option<OccluderSchedule> {
    Some(OccluderSchedule::default())
}
fn default_max_ticks() -> u64 {
    400
}
fn default_threshold_fraction() -> f64 {
    0.05
}

impl ExperimentScenario {
    /// The scenario of the paper's `object` experiment run with `method`.
    pub fn paper(object: Object, method: Method) -> Self {
        Self {
            name: format!("{}-{}", object.name(), method.label().to_ascii_lowercase()),
            object,
            method,
            seed: 1,
            stiffness_scale: 1.0,
            size_scale: 1.0,
            target_offset_m: None,
            workspace_margin_m: default_workspace_margin(),
            occluder: default_occluder(),
            fill: if object == Object::Plate { Fill::Linear } else { Fill::Spn },
            model: None,
            max_ticks: default_max_ticks(),
            threshold_fraction: default_threshold_fraction(),
            sim: None,
            controller_saturation_mps: None,
            boundary_correction: true,
            correct_predictions: None,
            boundary_correction_length_m: None,
            resample_fused: None,
            keep_length: None,
            anchor_seen_ends: None,
        }
    }

    /// Parses and checks a scenario; unknown fields and bad values are errors.
    pub fn from_json(text: &str) -> anyhow::Result<Self> {
        let s: Self = serde_json::from_str(text).context("not a valid experiment scenario")?;
        s.validate()?;
        Ok(s)
    }

    /// Reads a scenario file.
    pub fn from_file(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        Self::from_json(&text).with_context(|| format!("in {}", path.display()))
    }

    /// Checks every value.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            !self.name.is_empty() && self.name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
            "name {:?} must be non-empty ASCII letters, digits, '-', '_' or '.'",
            self.name
        );
        if let Some(length) = self.boundary_correction_length_m {
            anyhow::ensure!(
                length.is_finite() && length >= 0.0,
                "boundary_correction_length_m {length} must be a finite length ≥ 0"
            );
        }
        for (field, v, lo, hi) in [
            ("stiffness_scale", self.stiffness_scale, 0.05, 20.0),
            ("size_scale", self.size_scale, 0.5, 1.5),
            // The exploration for Ĵ_0 moves ±step_m around the start, inside the box.
            (
                "workspace_margin_m",
                self.workspace_margin_m,
                shapeservo_planner::ExplorationConfig::default().step_m + 0.001,
                0.5,
            ),
            ("threshold_fraction", self.threshold_fraction, 1e-4, 0.5),
        ] {
            anyhow::ensure!(v.is_finite() && v >= lo && v <= hi, "{field} = {v} must be in [{lo}, {hi}]");
        }
        if let Some(offset) = self.target_offset_m {
            anyhow::ensure!(
                offset.iter().all(|v| v.is_finite() && v.abs() <= 0.2),
                "target_offset_m must be finite and within ±0.2 m per axis"
            );
            anyhow::ensure!(offset.iter().any(|v| v.abs() >= 1e-3), "target_offset_m must move the gripper at least 1 mm");
        }
        if let Some(o) = &self.occluder {
            o.validate()?;
        }
        if let Some(v) = self.controller_saturation_mps {
            anyhow::ensure!(v.is_finite() && v > 0.0 && v <= 1.0, "controller_saturation_mps = {v} must be in (0, 1] m/s");
        }
        anyhow::ensure!(self.max_ticks >= 1 && self.max_ticks <= 100_000, "max_ticks must be in 1..=100000");
        anyhow::ensure!(
            !(self.object == Object::Plate && self.fill == Fill::Spn && self.model.is_none()),
            "the SPN is trained for deformable objects only; fill a plate with \"linear\" or give a model"
        );
        Ok(())
    }

    /// The gripper offset of the demonstration.
    pub fn target_offset(&self) -> [f64; 3] {
        self.target_offset_m.unwrap_or_else(|| self.object.default_target_offset_m())
    }

    /// The sim world of this scenario: the object's default (or the `sim` file), with the
    /// scales applied, N of the object, and the sim's own occluder schedule turned off
    /// (the experiment moves its occluder itself).
    pub fn sim_scenario(&self) -> anyhow::Result<SimScenario> {
        let mut s = match &self.sim {
            Some(path) => SimScenario::from_json_str(
                &std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?,
            )
            .with_context(|| format!("in {}", path.display()))?,
            None => SimScenario::default_for(self.object.sim_kind()),
        };
        anyhow::ensure!(
            s.kind() == self.object.sim_kind(),
            "the sim scenario holds a {:?}, the experiment a {}",
            s.kind(),
            self.object.name()
        );
        s.name = self.name.clone();
        s.seed = self.seed;
        s.sample_points = self.object.num_points();
        s.occluder.schedule = shapeservo_sim::OccluderSchedule::Off;
        let k = self.stiffness_scale;
        let l = self.size_scale;
        match &mut s.object {
            ObjectParams::Cable(p) => {
                p.stretch_stiffness_n *= k;
                p.bending_stiffness_nm2 *= k;
                p.length_m *= l;
            }
            ObjectParams::Loop(p) => {
                p.stretch_stiffness_n *= k;
                p.bending_stiffness_nm2 *= k;
                p.circumference_m *= l;
            }
            ObjectParams::Sheet(p) => {
                p.membrane_stiffness_npm *= k;
                p.bending_stiffness_nm *= k;
                p.size_m = p.size_m.map(|v| v * l);
            }
            ObjectParams::Plate(p) => {
                p.size_m = p.size_m.map(|v| v * l);
            }
        }
        s.validate().context("the scaled sim scenario is not valid")?;
        Ok(s)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_scenario_with_an_unknown_field_is_rejected() {
        let err = ExperimentScenario::from_json(r#"{"name":"a","object":"cable","method":"cm3","horizn":5}"#).unwrap_err();
        assert!(format!("{err:#}").contains("unknown field `horizn`"), "{err:#}");
        let err = ExperimentScenario::from_json(
            r#"{"name":"a","object":"cable","method":"cm3","occluder":{"start_tick":1,"end_tick":5,"sise_m":0.1}}"#,
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("unknown field `sise_m`"), "{err:#}");
    }

    #[test]
    fn the_smallest_scenario_takes_the_documented_defaults() {
        let s = ExperimentScenario::from_json(r#"{"name":"a","object":"loop","method":"cm1"}"#).unwrap();
        assert_eq!(s.fill, Fill::Spn);
        assert_eq!(s.max_ticks, 400);
        assert_eq!(s.occluder, Some(OccluderSchedule::default()));
        assert_eq!(s.target_offset(), Object::Loop.default_target_offset_m());
        let sim = s.sim_scenario().unwrap();
        assert_eq!(sim.sample_points, 64);
        assert_eq!(sim.occluder.schedule, shapeservo_sim::OccluderSchedule::Off);
    }

    #[test]
    fn bad_values_are_rejected_with_the_field_named() {
        for (json, field) in [
            (r#"{"name":"a","object":"cable","method":"cm3","stiffness_scale":-1}"#, "stiffness_scale"),
            (r#"{"name":"a b","object":"cable","method":"cm3"}"#, "name"),
            (r#"{"name":"a","object":"cable","method":"cm3","target_offset_m":[0,0,0]}"#, "target_offset_m"),
            (r#"{"name":"a","object":"cable","method":"cm3","occluder":{"start_tick":9,"end_tick":3}}"#, "start_tick"),
            (r#"{"name":"a","object":"plate","method":"cm3"}"#, "plate"),
            (r#"{"name":"a","object":"rope","method":"cm3"}"#, "rope"),
        ] {
            let err = format!("{:#}", ExperimentScenario::from_json(json).unwrap_err());
            assert!(err.contains(field), "{json}: {err}");
        }
    }

    #[test]
    fn the_scales_reach_the_sim_object() {
        let mut s = ExperimentScenario::paper(Object::Cable, Method::Cm3);
        s.stiffness_scale = 2.0;
        s.size_scale = 0.8;
        let base = SimScenario::default_for(ObjectKind::Cable);
        let (ObjectParams::Cable(a), ObjectParams::Cable(b)) = (&base.object, &s.sim_scenario().unwrap().object) else {
            panic!("not a cable")
        };
        assert_eq!(b.bending_stiffness_nm2, 2.0 * a.bending_stiffness_nm2);
        assert!((b.length_m - 0.8 * a.length_m).abs() < 1e-12);
    }
}
