//! Synthetic RGB-D scenes drawn pixel by pixel for the tests and benches.
#![allow(dead_code, clippy::unwrap_used, clippy::panic)]

use nalgebra::Point3;
use shapeservo_edge_camera::{FrameMeta, Intrinsics, RgbdFrame};

pub const W: u32 = 640;
pub const H: u32 = 480;
pub const RED: [u8; 3] = [200, 30, 30];
pub const GREEN: [u8; 3] = [30, 190, 40];
pub const BROWN: [u8; 3] = [140, 90, 45];
pub const BACKGROUND: [u8; 3] = [90, 95, 110];

pub fn intrinsics() -> Intrinsics {
    Intrinsics::pinhole(385.0, 385.0, 320.0, 240.0)
}

/// A scene: colour, depth in metres per pixel, drawn in layers.
pub struct Scene {
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f64>,
}

impl Scene {
    /// A background plane tilted slightly, 1.0 m away at the centre.
    pub fn new() -> Self {
        let mut depth_m = vec![0.0; (W * H) as usize];
        for y in 0..H {
            for x in 0..W {
                depth_m[(y * W + x) as usize] = 1.0 + 0.0002 * (x as f64 - 320.0);
            }
        }
        let mut rgb = Vec::with_capacity((W * H * 3) as usize);
        for _ in 0..W * H {
            rgb.extend_from_slice(&BACKGROUND);
        }
        Self { rgb, depth_m }
    }

    pub fn set(&mut self, x: i64, y: i64, colour: [u8; 3], z: f64) {
        if x < 0 || y < 0 || x >= W as i64 || y >= H as i64 {
            return;
        }
        let i = (y as u32 * W + x as u32) as usize;
        self.rgb[3 * i..3 * i + 3].copy_from_slice(&colour);
        self.depth_m[i] = z;
    }

    /// A thick polyline with flat ends, at depth `z(x, y)`.
    pub fn polyline(&mut self, pts: &[(f64, f64)], half_width: f64, colour: [u8; 3], z: impl Fn(f64, f64) -> f64) {
        for y in 0..H as i64 {
            for x in 0..W as i64 {
                let (px, py) = (x as f64, y as f64);
                let hit = pts.windows(2).any(|s| {
                    let (a, b) = (s[0], s[1]);
                    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
                    let len2 = dx * dx + dy * dy;
                    let t = ((px - a.0) * dx + (py - a.1) * dy) / len2;
                    if !(0.0..=1.0).contains(&t) {
                        // Joints between segments are filled by a disc, the ends stay flat.
                        return false;
                    }
                    let (cx, cy) = (a.0 + t * dx, a.1 + t * dy);
                    (px - cx).powi(2) + (py - cy).powi(2) <= half_width * half_width
                }) || pts[1..pts.len() - 1]
                    .iter()
                    .any(|c| (px - c.0).powi(2) + (py - c.1).powi(2) <= half_width * half_width);
                if hit {
                    self.set(x, y, colour, z(px, py));
                }
            }
        }
    }

    pub fn disc(&mut self, centre: (f64, f64), radius: f64, colour: [u8; 3], z: f64) {
        self.ring(centre, 0.0, radius, colour, |_, _| z);
    }

    pub fn ring(&mut self, centre: (f64, f64), r_in: f64, r_out: f64, colour: [u8; 3], z: impl Fn(f64, f64) -> f64) {
        for y in 0..H as i64 {
            for x in 0..W as i64 {
                let d2 = (x as f64 - centre.0).powi(2) + (y as f64 - centre.1).powi(2);
                if d2 <= r_out * r_out && d2 >= r_in * r_in {
                    self.set(x, y, colour, z(x as f64, y as f64));
                }
            }
        }
    }

    pub fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, colour: [u8; 3], z: f64) {
        for y in y0..=y1 {
            for x in x0..=x1 {
                self.set(x, y, colour, z);
            }
        }
    }

    /// A convex quadrilateral (corners in order).
    pub fn quad(&mut self, c: [(f64, f64); 4], colour: [u8; 3], z: impl Fn(f64, f64) -> f64) {
        for y in 0..H as i64 {
            for x in 0..W as i64 {
                let (px, py) = (x as f64, y as f64);
                let mut sign = 0.0f64;
                let inside = (0..4).all(|k| {
                    let (a, b) = (c[k], c[(k + 1) % 4]);
                    let cross = (b.0 - a.0) * (py - a.1) - (b.1 - a.1) * (px - a.0);
                    if cross == 0.0 {
                        return true;
                    }
                    if sign == 0.0 {
                        sign = cross.signum();
                    }
                    cross.signum() == sign
                });
                if inside {
                    self.set(x, y, colour, z(px, py));
                }
            }
        }
    }

    pub fn frame(&self, seq: u64) -> RgbdFrame {
        let depth_mm = self.depth_m.iter().map(|z| (z * 1000.0).round() as u16).collect();
        RgbdFrame::new(
            FrameMeta { seq, timestamp_ns: seq * 100_000_000, device_timestamp_ns: None, width: W, height: H, intrinsics: intrinsics(), depth_scale_m: 0.001 },
            self.rgb.clone(),
            depth_mm,
        )
        .unwrap()
    }
}

/// The object plane used by the tests: a little tilted, 0.8 m away.
pub fn object_depth(x: f64, _y: f64) -> f64 {
    0.8 + 0.0001 * (x - 320.0)
}

pub fn deproject(p: (f64, f64)) -> Point3<f64> {
    intrinsics().deproject(p.0, p.1, object_depth(p.0, p.1))
}

/// Points of the 3D polyline through `pts` (pixels on the object plane),
/// equidistant in 3D arc length; `closed` spaces them over the loop.
pub fn truth_resampled(pts: &[(f64, f64)], n: usize, closed: bool) -> Vec<Point3<f64>> {
    // Densify in pixels first: the plane is curved in 3D only slightly.
    let mut dense = Vec::new();
    let segs = if closed { pts.len() } else { pts.len() - 1 };
    for s in 0..segs {
        let (a, b) = (pts[s], pts[(s + 1) % pts.len()]);
        for k in 0..100 {
            let t = k as f64 / 100.0;
            dense.push(deproject((a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)));
        }
    }
    if closed {
        dense.push(dense[0]);
    } else {
        dense.push(deproject(pts[pts.len() - 1]));
    }
    let mut cum = vec![0.0];
    for w in dense.windows(2) {
        let last = *cum.last().unwrap();
        cum.push(last + (w[1] - w[0]).norm());
    }
    let total = *cum.last().unwrap();
    let step = if closed { total / n as f64 } else { total / (n - 1) as f64 };
    (0..n)
        .map(|i| {
            let target = step * i as f64;
            let k = cum.iter().position(|&c| c >= target).unwrap_or(cum.len() - 1).max(1);
            let t = (target - cum[k - 1]) / (cum[k] - cum[k - 1]).max(1e-12);
            dense[k - 1] + (dense[k] - dense[k - 1]) * t.clamp(0.0, 1.0)
        })
        .collect()
}

/// The cable used by most tests: an S-curve from left to right.
pub fn cable_points() -> Vec<(f64, f64)> {
    (0..=40)
        .map(|i| {
            let t = i as f64 / 40.0;
            (100.0 + 440.0 * t, 240.0 + 90.0 * (t * std::f64::consts::PI * 1.5).sin())
        })
        .collect()
}

pub fn cable_scene() -> Scene {
    let mut s = Scene::new();
    let pts = cable_points();
    s.polyline(&pts, 6.0, RED, object_depth);
    // The gripper's marker just past the left end.
    s.disc((88.0, 240.0), 9.0, GREEN, 0.78);
    s
}

/// A ring (radii 70 and 100 px, centred in the image) that the gripper pinches
/// at its top: the marker covers the ring's whole width there, so the object
/// mask alone is a C.
pub fn pinched_ring_scene() -> Scene {
    let mut s = Scene::new();
    s.ring((320.0, 240.0), 70.0, 100.0, RED, object_depth);
    s.disc((320.0, 155.0), 18.0, GREEN, 0.79);
    s
}

pub fn max_error(a: &[Point3<f64>], b: &[Point3<f64>]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).fold(0.0, f64::max)
}

pub fn mean_error(a: &[Point3<f64>], b: &[Point3<f64>]) -> f64 {
    a.iter().zip(b).map(|(p, q)| (p - q).norm()).sum::<f64>() / a.len() as f64
}
