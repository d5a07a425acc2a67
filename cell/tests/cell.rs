//! The in-process cell end to end on the default cable: demonstrate a target, servo to it
//! through a fixed occluder with hidden points held, and check what each tick reports.
#![allow(clippy::unwrap_used, clippy::panic)]

use nalgebra::Vector3;
use shapeservo_cell::config::{planner, planner_workspace, safety};
use shapeservo_cell::{CONTROL_PERIOD_S, Cell, CellConfig, Fill, FillInput, Hold, OccluderSchedule, demonstrate};
use shapeservo_edge_camera::node::NodeConfig;
use shapeservo_planner::Phase;
use shapeservo_protocol::FilledFrom;
use shapeservo_sim::{ObjectKind, OccluderSchedule as SimSchedule, Scenario};

fn cable() -> Scenario {
    let mut sim = Scenario::default_for(ObjectKind::Cable);
    sim.occluder.schedule = SimSchedule::Off;
    sim
}

/// The cell's config, with the planner's solves bounded by iterations only: a live planner
/// stops the RTM and the MPC at wall-clock deadlines, which a loaded test machine reaches
/// at different points from run to run, and a test's outcome must not depend on its load.
fn config(sim: &Scenario, threshold: f64, occluder: Option<OccluderSchedule>) -> CellConfig {
    let mut planner = planner(CONTROL_PERIOD_S, threshold, planner_workspace(sim));
    planner.mpc.solver_time_limit_s = None;
    if let shapeservo_planner::config::EstimatorConfig::Rtm(rtm) = &mut planner.estimator {
        rtm.max_solve_time_s = None;
    }
    CellConfig {
        camera: NodeConfig::for_sim(sim),
        planner,
        safety: safety(sim, CONTROL_PERIOD_S),
        sim: sim.clone(),
        occluder,
        occluder_phase: 0.0,
    }
}

#[test]
fn the_cell_servoes_the_cable_through_a_held_occlusion() {
    let sim = cable();
    let demo = demonstrate(&sim, &NodeConfig::for_sim(&sim), Vector3::new(-0.03, 0.02, -0.02), CONTROL_PERIOD_S).unwrap();
    // 8 % of the task: the features' depth noise at rest is about half of 5 %, so a 5 %
    // threshold, which must hold for several seen ticks in a row, ends by chance.
    let threshold = 0.08 * demo.initial_error();
    let occluder = OccluderSchedule::fixed(5..20, 0.55, 0.075, 0.4);
    let mut cell = Cell::new(config(&sim, threshold, Some(occluder)), demo.target.features.clone(), Box::new(Hold)).unwrap();
    let (mut occluded, mut held, mut servo) = (0, 0, 0);
    let mut converged = false;
    for k in 1..=400u64 {
        let tick = cell.tick().unwrap();
        assert_eq!(tick.seq, k);
        assert!(tick.world_fault.is_none(), "{:?}", tick.world_fault);
        assert_eq!(tick.robot.counters.ticks, k, "the governor ran on every tick");
        // Nothing the planner commanded bypassed the governor's limits.
        assert!(tick.applied_mps().amax() <= 0.01 + 1e-12);
        if let Some(s) = tick.servo_tick {
            assert_eq!(s, servo);
            servo += 1;
        }
        occluded += u64::from(tick.occluded);
        held += u64::from(tick.occluded && tick.observation.as_ref().is_some_and(|o| o.filled_from == FilledFrom::Hold));
        if tick.phase() == Phase::Done {
            converged = true;
            break;
        }
    }
    assert!(converged, "not converged after {servo} servo ticks");
    assert_eq!(occluded, 15, "the occluder covers servo ticks 5..20 only");
    assert!(held > 0, "no occluded frame was filled by holding");
    let (final_error, _) = cell.clear_view_error().unwrap();
    assert!(final_error.unwrap() < 2.0 * threshold, "{final_error:?} against {threshold}");
}

/// A fill that predicts "no change" and counts its calls.
struct Still(u32);

impl Fill for Still {
    fn model_id(&self) -> &str {
        "still"
    }

    fn predict(&mut self, input: &FillInput) -> anyhow::Result<Option<Vec<[f64; 3]>>> {
        self.0 += 1;
        Ok(Some(input.c_k.clone()))
    }
}

#[test]
fn predictions_fill_the_occluded_frames_and_the_planner_sees_a_live_predictor() {
    let sim = cable();
    let demo = demonstrate(&sim, &NodeConfig::for_sim(&sim), Vector3::new(0.0, 0.02, 0.0), CONTROL_PERIOD_S).unwrap();
    let occluder = OccluderSchedule::fixed(2..12, 0.55, 0.075, 0.4);
    let mut fill = Still(0);
    {
        let mut cell = Cell::new(config(&sim, 0.05 * demo.initial_error(), Some(occluder)), demo.target.features, Box::new(&mut fill)).unwrap();
        let mut predicted = 0;
        while cell.servo_ticks() < 14 {
            let tick = cell.tick().unwrap();
            let filled = tick.observation.as_ref().map(|o| &o.filled_from);
            if tick.occluded {
                assert!(matches!(filled, Some(FilledFrom::Prediction { model, .. }) if model.as_str() == "still"), "{filled:?}");
                predicted += 1;
            }
            assert!(tick.seq < 500, "the planner never started servoing");
        }
        assert_eq!(predicted, 10);
    }
    assert!(fill.0 > 10, "the fill was asked {} times", fill.0);
}

/// The truth fill offers the next frame's clear view: fused under the occluder, the hidden
/// points lie where the clear view has them, to within the fusion's own error. "No
/// change", which the cable's motion leaves behind, is farther off on the same ticks.
#[test]
fn the_truth_fill_fills_the_hidden_points_with_the_next_clear_view() {
    let sim = cable();
    let demo = demonstrate(&sim, &NodeConfig::for_sim(&sim), Vector3::new(0.0, 0.02, 0.0), CONTROL_PERIOD_S).unwrap();
    let mean_fill_error = |fill: Box<dyn Fill>| {
        let occluder = OccluderSchedule::fixed(2..12, 0.55, 0.075, 0.4);
        let mut cell = Cell::new(config(&sim, 0.05 * demo.initial_error(), Some(occluder)), demo.target.features.clone(), fill).unwrap();
        let mut errors = Vec::new();
        while cell.servo_ticks() < 14 {
            let tick = cell.tick().unwrap();
            if tick.occluded
                && let (Some(obs), Some(clear)) = (tick.observation.as_ref().filter(|o| o.usable), tick.clear_points.as_ref())
            {
                assert!(matches!(obs.filled_from, FilledFrom::Prediction { .. }), "{:?}", obs.filled_from);
                errors.extend(shapeservo_cell::metrics::fill_error(&obs.points, &obs.visible, clear));
            }
            assert!(tick.seq < 500, "the planner never started servoing");
        }
        assert_eq!(errors.len(), 10, "{errors:?}");
        errors.iter().sum::<f64>() / errors.len() as f64
    };
    let truth = mean_fill_error(Box::new(shapeservo_cell::Truth));
    let still = mean_fill_error(Box::new(Still(0)));
    assert!(truth < 0.0005, "truth fill {:.2} mm", truth * 1e3);
    assert!(still > 2.0 * truth, "no change {:.2} mm against truth {:.2} mm", still * 1e3, truth * 1e3);
    eprintln!("fill error: truth {:.2} mm, no change {:.2} mm", truth * 1e3, still * 1e3);
}
