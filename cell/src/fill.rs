//! What fills the part of the object the occluder hides: a one-step shape predictor, as
//! the predictor service runs it, or nothing (the camera edge's fusion then holds the last
//! fused shape).
//!
//! The trait keeps this crate free of libtorch: the SPN and the linear J_c model live in
//! `shapeservo-gpu-predictor`, and their callers (the experiments) implement [`Fill`] for
//! them.

/// What a predictor is given at tick k: the fused shape c̄_k (camera frame, the camera
/// edge's order), the gripper position r_k and the command u_k.
#[derive(Debug, Clone, PartialEq)]
pub struct FillInput {
    pub c_k: Vec<[f64; 3]>,
    pub r_k: [f64; 3],
    pub u_k: [f64; 3],
    /// The next frame's clear view as the camera edge extracts it, given only to a fill
    /// that asks for it ([`Fill::needs_next_clear_view`]) and only when that view was
    /// usable.
    pub next_clear: Option<Vec<[f64; 3]>>,
}

/// A one-step shape predictor: ĉ_{k+1} from c̄_k, r_k and u_k.
pub trait Fill {
    /// The model id the camera edge records in `filled_from`.
    fn model_id(&self) -> &str;

    /// Whether the planner sees a predictor alive (its liveliness token on the nodes).
    fn alive(&self) -> bool {
        true
    }

    /// Whether [`FillInput::next_clear`] is to be rendered for it (the cell renders the
    /// next world an extra time).
    fn needs_next_clear_view(&self) -> bool {
        false
    }

    /// The shape expected at the next frame, or none when this fill does not predict.
    fn predict(&mut self, input: &FillInput) -> anyhow::Result<Option<Vec<[f64; 3]>>>;
}

/// The fusion's own floor: a "prediction" that is the next frame's clear view exactly, as
/// the camera edge extracts it (same depth noise, same order). No predictor can do better,
/// so the fill error it leaves is what the fusion costs.
#[derive(Debug, Clone, Copy, Default)]
pub struct Truth;

impl Fill for Truth {
    fn model_id(&self) -> &str {
        "truth"
    }

    fn needs_next_clear_view(&self) -> bool {
        true
    }

    fn predict(&mut self, input: &FillInput) -> anyhow::Result<Option<Vec<[f64; 3]>>> {
        Ok(input.next_clear.clone())
    }
}

/// No predictor: hidden points keep their last fused position.
#[derive(Debug, Clone, Copy, Default)]
pub struct Hold;

impl Fill for Hold {
    fn model_id(&self) -> &str {
        "hold"
    }

    fn alive(&self) -> bool {
        false
    }

    fn predict(&mut self, _input: &FillInput) -> anyhow::Result<Option<Vec<[f64; 3]>>> {
        Ok(None)
    }
}

/// A fill borrowed for one run.
impl<F: Fill + ?Sized> Fill for &mut F {
    fn model_id(&self) -> &str {
        (**self).model_id()
    }

    fn needs_next_clear_view(&self) -> bool {
        (**self).needs_next_clear_view()
    }

    fn alive(&self) -> bool {
        (**self).alive()
    }

    fn predict(&mut self, input: &FillInput) -> anyhow::Result<Option<Vec<[f64; 3]>>> {
        (**self).predict(input)
    }
}
