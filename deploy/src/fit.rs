//! `shapeservo fit`: features, reconstruction and fitting error of one shape, as JSON.
//! It is how people check a feature spec on their own recorded shapes.

use anyhow::{Context, bail};
use nalgebra::Point3;
use shapeservo_shape::{FeatureExtractor, FeatureSpec, ShapeKind};

/// The points of one shape, as `[[x, y, z], ...]` or `{"points": [[x, y, z], ...]}`.
pub fn parse_points(text: &str) -> anyhow::Result<Vec<Point3<f64>>> {
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Input {
        Bare(Vec<[f64; 3]>),
        Wrapped { points: Vec<[f64; 3]> },
    }
    let input: Input = serde_json::from_str(text)
        .context("points must be a JSON array of [x, y, z] triples, or {\"points\": [...]}")?;
    let points = match input {
        Input::Bare(p) | Input::Wrapped { points: p } => p,
    };
    if points.is_empty() {
        bail!("no points given");
    }
    if let Some(i) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        bail!("point {i} is not finite");
    }
    Ok(points.into_iter().map(Point3::from).collect())
}

/// Parses a spec file (the shape crate's `SpecParams` JSON; validated while parsing).
pub fn parse_spec(text: &str) -> anyhow::Result<FeatureSpec> {
    serde_json::from_str(text).context("invalid feature spec")
}

/// The Table 3 default spec for `kind` (`centerline`, `contour`, `surface`, `rigid`).
pub fn table3(kind: &str) -> anyhow::Result<FeatureSpec> {
    let kind = match kind {
        "centerline" => ShapeKind::Centerline,
        "contour" => ShapeKind::Contour,
        "surface" => ShapeKind::Surface,
        "rigid" => ShapeKind::Rigid,
        other => bail!("unknown shape kind {other:?}: use centerline, contour, surface or rigid"),
    };
    Ok(FeatureSpec::table3(kind))
}

/// Fits `points` with `spec`. Curves with a point count other than the spec's N are first
/// resampled to N equidistant points along their arc length.
/// The points as the spec fits them: curves resampled to its N equidistant points, other
/// shapes taken as they are (they must have exactly N).
pub fn resample_for(spec: &FeatureSpec, points: &[Point3<f64>]) -> anyhow::Result<Vec<Point3<f64>>> {
    let n = spec.num_points();
    if points.len() == n {
        return Ok(points.to_vec());
    }
    if !spec.kind().is_curve() {
        bail!("a {} spec needs exactly {n} ordered points, got {}", spec.kind().name(), points.len());
    }
    let closed = matches!(spec.kind(), ShapeKind::Contour);
    shapeservo_shape::resample_polyline(points, n, closed).context("cannot resample the curve")
}

pub fn fit(spec: &FeatureSpec, points: &[Point3<f64>]) -> anyhow::Result<serde_json::Value> {
    let mut extractor = FeatureExtractor::new(spec).context("cannot build the extractor")?;
    let n = spec.num_points();
    let resampled = resample_for(spec, points)?;
    let features = extractor.features(&resampled).context("fit failed")?;
    let reconstruction = match spec.kind() {
        ShapeKind::Surface => extractor.reconstruct_surface(&features, &resampled),
        _ => extractor.reconstruct(&features),
    }
    .context("reconstruction failed")?;
    let error = shapeservo_shape::mean_distance(&resampled, &reconstruction)?;
    let max_error = resampled
        .iter()
        .zip(&reconstruction)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max);
    Ok(serde_json::json!({
        "kind": spec.kind().name(),
        "spec_hash": format!("{:016x}", spec.spec_hash()),
        "feature_dim": features.len(),
        "features": features,
        "resampled": points.len() != n,
        "reconstruction": reconstruction.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
        "fitting_error_m": error,
        "max_point_error_m": max_error,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cable(n: usize) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let t = i as f64 / (n - 1) as f64;
                Point3::new(0.4 * t, 0.05 * (3.0 * t).sin(), 0.8 - 0.1 * t * t)
            })
            .collect()
    }

    #[test]
    fn fits_a_table3_centerline_with_small_error() {
        let spec = table3("centerline").unwrap();
        let out = fit(&spec, &cable(200)).unwrap();
        assert_eq!(out["resampled"], true);
        assert_eq!(out["feature_dim"].as_u64().unwrap() as usize, spec.feature_dim());
        let err = out["fitting_error_m"].as_f64().unwrap();
        assert!(err < 1e-3, "{err}");
    }

    #[test]
    fn spec_round_trips_and_bad_input_is_clear() {
        let spec = table3("contour").unwrap();
        let text = serde_json::to_string(&spec).unwrap();
        assert_eq!(parse_spec(&text).unwrap(), spec);
        assert!(parse_spec("{\"kind\": \"centerline\", \"bogus\": 1}").is_err());
        assert!(table3("blob").is_err());
        assert!(parse_points("[[0, 0, 0], [1, 2]]").is_err());
        assert!(parse_points("[]").is_err());
        assert_eq!(parse_points("{\"points\": [[0, 0, 1]]}").unwrap().len(), 1);
        let surface = table3("surface").unwrap();
        assert!(fit(&surface, &cable(7)).is_err());
    }
}
