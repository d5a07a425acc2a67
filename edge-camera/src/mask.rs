//! HSV classification, binary masks, morphology and connected components.

use serde::{Deserialize, Serialize};

use crate::CameraError;

/// An HSV box in OpenCV units: hue 0..=179 (degrees / 2), saturation and value 0..=255.
///
/// `h_min > h_max` means a range that wraps through 0 (reds).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HsvRange {
    pub h_min: u8,
    pub h_max: u8,
    pub s_min: u8,
    pub s_max: u8,
    pub v_min: u8,
    pub v_max: u8,
}

impl HsvRange {
    pub fn validate(&self, field: &'static str) -> Result<(), CameraError> {
        let bad = |reason: String| Err(CameraError::InvalidConfig { field, reason });
        if self.h_min > 179 || self.h_max > 179 {
            return bad(format!("hue bounds {}..{} exceed 179", self.h_min, self.h_max));
        }
        if self.s_min > self.s_max {
            return bad(format!("s_min {} > s_max {}", self.s_min, self.s_max));
        }
        if self.v_min > self.v_max {
            return bad(format!("v_min {} > v_max {}", self.v_min, self.v_max));
        }
        Ok(())
    }

    #[inline]
    fn contains_hue(&self, h: u8) -> bool {
        if self.h_min <= self.h_max {
            h >= self.h_min && h <= self.h_max
        } else {
            h >= self.h_min || h <= self.h_max
        }
    }

    /// Tests one RGB pixel. Saturation and value are checked before hue, so
    /// most background pixels never pay for the hue division.
    #[inline]
    pub fn contains_rgb(&self, r: u8, g: u8, b: u8) -> bool {
        let max = r.max(g).max(b);
        if max < self.v_min || max > self.v_max {
            return false;
        }
        let min = r.min(g).min(b);
        let s = if max == 0 {
            0
        } else {
            ((u32::from(max - min) * 255 + u32::from(max) / 2) / u32::from(max)) as u8
        };
        if s < self.s_min || s > self.s_max {
            return false;
        }
        self.contains_hue(hue(r, g, b, max, min))
    }
}

/// Hue in OpenCV units (0..=179), from the standard hexcone formula.
#[inline]
fn hue(r: u8, g: u8, b: u8, max: u8, min: u8) -> u8 {
    let diff = i32::from(max) - i32::from(min);
    if diff == 0 {
        return 0;
    }
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    let deg = if max as i32 == r {
        60 * (g - b) / diff
    } else if max as i32 == g {
        120 + 60 * (b - r) / diff
    } else {
        240 + 60 * (r - g) / diff
    };
    let deg = if deg < 0 { deg + 360 } else { deg };
    ((deg / 2) % 180) as u8
}

/// Converts one RGB pixel to OpenCV-style HSV, for tools that pick ranges.
pub fn rgb_to_hsv(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let s = if max == 0 {
        0
    } else {
        ((u32::from(max - min) * 255 + u32::from(max) / 2) / u32::from(max)) as u8
    };
    (hue(r, g, b, max, min), s, max)
}

/// An inclusive rectangle of pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Roi {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

impl Roi {
    pub fn grown(self, by: usize, width: usize, height: usize) -> Self {
        Self {
            x0: self.x0.saturating_sub(by),
            y0: self.y0.saturating_sub(by),
            x1: (self.x1 + by).min(width - 1),
            y1: (self.y1 + by).min(height - 1),
        }
    }

    pub fn union(self, other: Self) -> Self {
        Self {
            x0: self.x0.min(other.x0),
            y0: self.y0.min(other.y0),
            x1: self.x1.max(other.x1),
            y1: self.y1.max(other.y1),
        }
    }
}

/// A binary image, one byte per pixel (0 or 1), row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl Mask {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0; width * height],
        }
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize) -> bool {
        self.data[y * self.width + x] != 0
    }

    /// Out-of-image coordinates read as unset.
    #[inline]
    pub fn get_signed(&self, x: i64, y: i64) -> bool {
        x >= 0
            && y >= 0
            && (x as usize) < self.width
            && (y as usize) < self.height
            && self.data[y as usize * self.width + x as usize] != 0
    }

    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&b| b != 0).count()
    }

    /// Bounding box of the set pixels, `None` when empty.
    pub fn bounding_box(&self) -> Option<Roi> {
        let mut roi: Option<Roi> = None;
        for y in 0..self.height {
            let row = &self.data[y * self.width..(y + 1) * self.width];
            let Some(first) = row.iter().position(|&b| b != 0) else {
                continue;
            };
            let last = row.iter().rposition(|&b| b != 0).unwrap_or(first);
            roi = Some(match roi {
                None => Roi { x0: first, y0: y, x1: last, y1: y },
                Some(r) => Roi {
                    x0: r.x0.min(first),
                    y0: r.y0,
                    x1: r.x1.max(last),
                    y1: y,
                },
            });
        }
        roi
    }

    /// Dilation with a (2r+1)² square, inside `roi` only.
    pub fn dilate(&mut self, radius: usize, roi: Roi, scratch: &mut Vec<u8>) {
        self.morph(radius, roi, scratch, false);
    }

    /// Erosion with a (2r+1)² square, inside `roi` only; outside the image counts as set,
    /// so objects touching the border do not shrink away from it.
    pub fn erode(&mut self, radius: usize, roi: Roi, scratch: &mut Vec<u8>) {
        self.morph(radius, roi, scratch, true);
    }

    /// Opening removes specks thinner than the element; closing fills pinholes.
    pub fn open(&mut self, radius: usize, roi: Roi, scratch: &mut Vec<u8>) {
        if radius > 0 {
            self.erode(radius, roi, scratch);
            self.dilate(radius, roi, scratch);
        }
    }

    pub fn close(&mut self, radius: usize, roi: Roi, scratch: &mut Vec<u8>) {
        if radius > 0 {
            self.dilate(radius, roi, scratch);
            self.erode(radius, roi, scratch);
        }
    }

    /// Separable square min/max filter by running counts: the cost does not
    /// grow with the radius.
    fn morph(&mut self, radius: usize, roi: Roi, scratch: &mut Vec<u8>, erode: bool) {
        if radius == 0 {
            return;
        }
        let w = self.width;
        scratch.clear();
        scratch.resize(self.data.len(), 0);
        scratch.copy_from_slice(&self.data);
        // Rows: data -> scratch.
        for y in roi.y0..=roi.y1 {
            let row = y * w;
            let (lo, hi) = (roi.x0, roi.x1);
            for x in lo..=hi {
                let a = x.saturating_sub(radius);
                let b = (x + radius).min(w - 1);
                // Small radii: direct window; the row is short and in cache.
                let window = &self.data[row + a..=row + b];
                let set = window.iter().filter(|&&v| v != 0).count();
                let full = b - a + 1;
                scratch[row + x] = if erode { u8::from(set == full) } else { u8::from(set > 0) };
            }
        }
        // Columns: scratch -> data, running count per column.
        let h = self.height;
        for x in roi.x0..=roi.x1 {
            let mut set = 0usize;
            let mut full = 0usize;
            let a0 = roi.y0.saturating_sub(radius);
            let b0 = (roi.y0 + radius).min(h - 1);
            for y in a0..=b0 {
                set += usize::from(scratch[y * w + x] != 0);
                full += 1;
            }
            for y in roi.y0..=roi.y1 {
                self.data[y * w + x] = if erode { u8::from(set == full) } else { u8::from(set > 0) };
                // Slide the window down by one row.
                if y >= radius {
                    let out = y - radius;
                    if out >= a0 {
                        set -= usize::from(scratch[out * w + x] != 0);
                        full -= 1;
                    }
                }
                let inn = y + radius + 1;
                if inn < h {
                    set += usize::from(scratch[inn * w + x] != 0);
                    full += 1;
                }
            }
        }
    }

    /// Clears connected components (8-connected) smaller than `min_pixels`
    /// and returns the number of components kept.
    pub fn remove_small_components(&mut self, min_pixels: usize, roi: Roi, stack: &mut Vec<usize>, seen: &mut Vec<u8>) -> usize {
        let w = self.width;
        seen.clear();
        seen.resize(self.data.len(), 0);
        let mut kept = 0;
        let mut members: Vec<usize> = Vec::new();
        for y in roi.y0..=roi.y1 {
            for x in roi.x0..=roi.x1 {
                let start = y * w + x;
                if self.data[start] == 0 || seen[start] != 0 {
                    continue;
                }
                members.clear();
                stack.clear();
                stack.push(start);
                seen[start] = 1;
                while let Some(p) = stack.pop() {
                    members.push(p);
                    let (px, py) = (p % w, p / w);
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            let (nx, ny) = (px as i64 + dx, py as i64 + dy);
                            if nx < roi.x0 as i64 || ny < roi.y0 as i64 || nx > roi.x1 as i64 || ny > roi.y1 as i64 {
                                continue;
                            }
                            let q = ny as usize * w + nx as usize;
                            if self.data[q] != 0 && seen[q] == 0 {
                                seen[q] = 1;
                                stack.push(q);
                            }
                        }
                    }
                }
                if members.len() < min_pixels {
                    for &p in &members {
                        self.data[p] = 0;
                    }
                } else {
                    kept += 1;
                }
            }
        }
        kept
    }
}

/// Classifies every pixel against the object, marker and occluder ranges in one pass.
/// Returns the three masks' pixel counts.
pub fn classify(
    rgb: &[u8],
    object: &HsvRange,
    marker: Option<&HsvRange>,
    occluder: Option<&HsvRange>,
    object_mask: &mut Mask,
    marker_mask: &mut Mask,
    occluder_mask: &mut Mask,
) -> [usize; 3] {
    let mut counts = [0usize; 3];
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        let (r, g, b) = (px[0], px[1], px[2]);
        let o = object.contains_rgb(r, g, b);
        object_mask.data[i] = u8::from(o);
        counts[0] += usize::from(o);
        let m = !o && marker.is_some_and(|m| m.contains_rgb(r, g, b));
        marker_mask.data[i] = u8::from(m);
        counts[1] += usize::from(m);
        let c = !o && !m && occluder.is_some_and(|c| c.contains_rgb(r, g, b));
        occluder_mask.data[i] = u8::from(c);
        counts[2] += usize::from(c);
    }
    counts
}
