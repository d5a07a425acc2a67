//! Writing a taught workspace box into a robot edge's node configuration
//! (`shapeservo robot teach-workspace --write`).
//!
//! Only the `"workspace": { … }` object of the file is replaced, so the rest of it
//! (its order, spacing and other values) stays as the lab wrote it, and the result is
//! loaded back as a node configuration before it replaces the file.

use std::path::Path;

use anyhow::{Context, bail, ensure};
use shapeservo_edge_robot::{NodeConfig, WorkspaceBox};

/// The box rounded inwards to 0.1 mm, so that the written figures read well and the
/// written box lies inside the taught one.
pub fn rounded_inwards(workspace: &WorkspaceBox) -> WorkspaceBox {
    let step = 1e4;
    WorkspaceBox {
        // The 1e-6 keeps a figure already on the grid (0.05 · 1e4 = 500.000…01) on it.
        min_m: workspace.min_m.map(|v| (v * step - 1e-6).ceil() / step),
        max_m: workspace.max_m.map(|v| (v * step + 1e-6).floor() / step),
    }
}

/// `text` with its one `"workspace"` object replaced by `workspace`.
pub fn replace_workspace(text: &str, workspace: &WorkspaceBox) -> anyhow::Result<String> {
    let key = "\"workspace\"";
    let mut found = text.match_indices(key);
    let (Some((at, _)), None) = (found.next(), found.next()) else {
        bail!("the configuration must hold exactly one \"workspace\" key");
    };
    let after_key = at + key.len();
    let open = after_key
        + text[after_key..].find('{').context("no object after \"workspace\"")?;
    ensure!(
        text[after_key..open].trim() == ":",
        "\"workspace\" is not followed by an object"
    );
    let close = open + text[open..].find('}').context("the workspace object is not closed")?;
    ensure!(!text[open + 1..close].contains('{'), "the workspace object holds another object");
    let fmt = |v: [f64; 3]| format!("[{:.4}, {:.4}, {:.4}]", v[0], v[1], v[2]);
    Ok(format!(
        "{}{{ \"min_m\": {}, \"max_m\": {} }}{}",
        &text[..open],
        fmt(workspace.min_m),
        fmt(workspace.max_m),
        &text[close + 1..]
    ))
}

/// Replaces the node configuration's `safety.workspace` at `path` by `workspace`
/// (rounded inwards to 0.1 mm), after checking that the new file loads as a node
/// configuration with that box. Returns the box written and the one it replaced.
pub fn write_into_node_config(path: &Path, workspace: &WorkspaceBox) -> anyhow::Result<(WorkspaceBox, WorkspaceBox)> {
    let before = NodeConfig::from_file(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let written = rounded_inwards(workspace);
    let new_text = replace_workspace(&text, &written).with_context(|| path.display().to_string())?;
    let parsed = NodeConfig::from_json_str(&new_text).map_err(|e| anyhow::anyhow!("the new {} does not load: {e}", path.display()))?;
    ensure!(
        parsed.safety.workspace == written,
        "the workspace of {} is not where the box was written (it has {:?})",
        path.display(),
        parsed.safety.workspace
    );
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, new_text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))?;
    Ok((written, before.safety.workspace))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_workspace_object_is_replaced() {
        let text = "{\n  \"safety\": {\n    \"max_speed_mps\": [0.01, 0.01, 0.01],\n    \"workspace\": { \"min_m\": [-0.60, -0.30, 0.05], \"max_m\": [-0.30, 0.30, 0.45] },\n    \"tick_period_s\": 0.1\n  }\n}\n";
        let b = WorkspaceBox { min_m: [-0.5, -0.2, 0.1], max_m: [-0.25, 0.2, 0.4] };
        let out = replace_workspace(text, &b).unwrap();
        assert_eq!(
            out,
            "{\n  \"safety\": {\n    \"max_speed_mps\": [0.01, 0.01, 0.01],\n    \"workspace\": { \"min_m\": [-0.5000, -0.2000, 0.1000], \"max_m\": [-0.2500, 0.2000, 0.4000] },\n    \"tick_period_s\": 0.1\n  }\n}\n"
        );
        assert!(replace_workspace("{\"safety\": {}}", &b).is_err());
        assert!(replace_workspace(&format!("{text}{text}"), &b).is_err());
        assert!(replace_workspace("{\"workspace\": [1]}", &b).is_err());
    }

    #[test]
    fn rounding_keeps_the_written_box_inside_the_taught_one() {
        let b = WorkspaceBox { min_m: [-0.612_34, 0.000_01, 0.05], max_m: [-0.300_06, 0.299_99, 0.45] };
        let r = rounded_inwards(&b);
        assert_eq!(r.min_m, [-0.6123, 0.0001, 0.05]);
        assert_eq!(r.max_m, [-0.3001, 0.2999, 0.45]);
    }
}
