//! Deprojection with hole-robust depth, smoothing and 3D arc-length resampling.

use nalgebra::Point3;

use crate::frame::RgbdFrame;
use crate::mask::Mask;

/// A vertex of a dense polyline: its 3D point, its pixel and whether the camera saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vertex {
    pub point: Point3<f64>,
    pub pixel: [f64; 2],
    pub visible: bool,
}

/// Depth lookup that survives holes: the median of the valid depths of object
/// pixels in a small window, widened step by step up to `max_radius`.
#[derive(Debug, Clone, Copy)]
pub struct DepthSampler {
    pub radius: usize,
    pub max_radius: usize,
    pub min_depth_m: f64,
    pub max_depth_m: f64,
}

impl DepthSampler {
    /// Depth in metres at pixel `(x, y)` from pixels of `mask`, `None` if no valid one is near.
    pub fn depth_m(&self, frame: &RgbdFrame, mask: &Mask, x: usize, y: usize, buf: &mut Vec<u16>) -> Option<f64> {
        let (w, h) = (frame.width as usize, frame.height as usize);
        let lo = (self.min_depth_m / frame.depth_scale_m).ceil().max(1.0);
        let hi = (self.max_depth_m / frame.depth_scale_m).floor();
        let mut radius = self.radius;
        loop {
            buf.clear();
            let (x0, x1) = (x.saturating_sub(radius), (x + radius).min(w - 1));
            let (y0, y1) = (y.saturating_sub(radius), (y + radius).min(h - 1));
            for yy in y0..=y1 {
                for xx in x0..=x1 {
                    let i = yy * w + xx;
                    let d = frame.depth_mm[i];
                    if mask.data[i] != 0 && f64::from(d) >= lo && f64::from(d) <= hi {
                        buf.push(d);
                    }
                }
            }
            if !buf.is_empty() {
                let mid = buf.len() / 2;
                let (_, median, _) = buf.select_nth_unstable(mid);
                return Some(f64::from(*median) * frame.depth_scale_m);
            }
            if radius >= self.max_radius {
                return None;
            }
            radius = (radius * 2).max(radius + 1).min(self.max_radius);
        }
    }
}

/// Symmetric moving average whose window shrinks near the ends, so the end
/// points stay where they are.
pub fn smooth_open(points: &mut [Vertex], half_window: usize, scratch: &mut Vec<Point3<f64>>) {
    let n = points.len();
    if half_window == 0 || n < 3 {
        return;
    }
    scratch.clear();
    scratch.extend(points.iter().map(|v| v.point));
    for i in 0..n {
        let h = half_window.min(i).min(n - 1 - i);
        let mut sum = nalgebra::Vector3::zeros();
        for p in &scratch[i - h..=i + h] {
            sum += p.coords;
        }
        points[i].point = Point3::from(sum / (2 * h + 1) as f64);
    }
}

/// Moving average on a closed polyline.
pub fn smooth_closed(points: &mut [Vertex], half_window: usize, scratch: &mut Vec<Point3<f64>>) {
    let n = points.len();
    if half_window == 0 || n < 2 * half_window + 1 {
        return;
    }
    scratch.clear();
    scratch.extend(points.iter().map(|v| v.point));
    for i in 0..n {
        let mut sum = nalgebra::Vector3::zeros();
        for k in 0..=2 * half_window {
            sum += scratch[(i + n + k - half_window) % n].coords;
        }
        points[i].point = Point3::from(sum / (2 * half_window + 1) as f64);
    }
}

/// Resamples a polyline to `count` points equidistant in 3D arc length (metres).
/// An open curve keeps both ends (ρ₁ = 0, ρ_N = 1, §III-A); a closed one starts
/// at the first vertex and spaces the points over the whole loop. A resampled
/// point is visible when both ends of the segment it falls on are.
/// Returns `None` for a curve of zero length.
pub fn resample(vertices: &[Vertex], count: usize, closed: bool) -> Option<Vec<Vertex>> {
    let n = vertices.len();
    if n < 2 || count < 2 {
        return None;
    }
    let segs = if closed { n } else { n - 1 };
    let mut cumulative = Vec::with_capacity(segs + 1);
    cumulative.push(0.0);
    let mut total = 0.0;
    for s in 0..segs {
        total += (vertices[(s + 1) % n].point - vertices[s].point).norm();
        cumulative.push(total);
    }
    if total.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || !total.is_finite() {
        return None;
    }
    let step = if closed { total / count as f64 } else { total / (count - 1) as f64 };
    let mut out = Vec::with_capacity(count);
    let mut seg = 0usize;
    for i in 0..count {
        let target = (step * i as f64).min(total);
        while seg + 1 < segs && cumulative[seg + 1] < target {
            seg += 1;
        }
        let (a, b) = (&vertices[seg], &vertices[(seg + 1) % n]);
        let len = cumulative[seg + 1] - cumulative[seg];
        let t = if len > 0.0 { ((target - cumulative[seg]) / len).clamp(0.0, 1.0) } else { 0.0 };
        out.push(Vertex {
            point: a.point + (b.point - a.point) * t,
            pixel: [a.pixel[0] + (b.pixel[0] - a.pixel[0]) * t, a.pixel[1] + (b.pixel[1] - a.pixel[1]) * t],
            visible: a.visible && b.visible,
        });
    }
    Some(out)
}

/// Fills the 3D points of vertices with no depth by linear interpolation, in
/// vertex order, between the nearest vertices that have one (`has_depth`).
/// Ends with no neighbour on one side copy the nearest one. Returns `false`
/// when no vertex has depth.
pub fn interpolate_missing(vertices: &mut [Vertex], has_depth: &[bool], closed: bool) -> bool {
    let n = vertices.len();
    let known: Vec<usize> = (0..n).filter(|&i| has_depth[i]).collect();
    let (Some(&first), Some(&last)) = (known.first(), known.last()) else {
        return false;
    };
    for pair in known.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        for i in a + 1..b {
            let t = (i - a) as f64 / (b - a) as f64;
            vertices[i].point = vertices[a].point + (vertices[b].point - vertices[a].point) * t;
        }
    }
    if closed {
        // Wrap: from `last` through the end and around to `first`.
        let gap = n - last + first;
        for k in 1..gap {
            let i = (last + k) % n;
            let t = k as f64 / gap as f64;
            vertices[i].point = vertices[last].point + (vertices[first].point - vertices[last].point) * t;
        }
    } else {
        for i in 0..first {
            vertices[i].point = vertices[first].point;
        }
        for i in last + 1..n {
            vertices[i].point = vertices[last].point;
        }
    }
    true
}
