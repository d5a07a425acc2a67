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

    #[inline]
    pub fn contains(&self, hsv: Hsv) -> bool {
        self.contains_sv(hsv.s, hsv.v) && self.contains_hue(hsv.h)
    }

    #[inline]
    fn contains_sv(&self, s: u8, v: u8) -> bool {
        v >= self.v_min && v <= self.v_max && s >= self.s_min && s <= self.s_max
    }

    /// The saturation and value test on `max` and `diff = max − min` without
    /// computing s: s = 255·diff/max ≥ s_min − ½ ⟺ 510·diff ≥ (2·s_min − 1)·max,
    /// and likewise for s_max. Branch-free, so the loop over pixels vectorises.
    #[inline]
    fn contains_max_diff(&self, max: u8, diff: u8) -> bool {
        let (m, d) = (u32::from(max), 510 * u32::from(diff));
        let lo = (2 * u32::from(self.s_min)).saturating_sub(1) * m;
        let hi = (2 * u32::from(self.s_max) + 1) * m;
        (max >= self.v_min) & (max <= self.v_max) & (d >= lo) & ((d < hi) | (self.s_max == 255))
    }

    /// Tests one RGB pixel.
    #[inline]
    pub fn contains_rgb(&self, r: u8, g: u8, b: u8) -> bool {
        self.contains(Hsv::from_rgb(r, g, b))
    }
}

/// A pixel in OpenCV-style HSV: hue 0..=179, saturation and value 0..=255.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hsv {
    pub h: u8,
    pub s: u8,
    pub v: u8,
}

/// Fixed-point reciprocals, so a pixel costs multiplications and no division:
/// `RECIP[d] = round(2^20 / d)`.
const RECIP: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut d = 1;
    while d < 256 {
        t[d] = ((1u32 << 20) + d as u32 / 2) / d as u32;
        d += 1;
    }
    t
};

impl Hsv {
    /// Standard hexcone conversion, hue in degrees halved.
    #[inline]
    pub fn from_rgb(r: u8, g: u8, b: u8) -> Self {
        let (s, v) = sat_val(r, g, b);
        Self { h: hue(r, g, b), s, v }
    }
}

/// Saturation and value: s = round(255·(max − min) / max), v = max.
#[inline]
fn sat_val(r: u8, g: u8, b: u8) -> (u8, u8) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let diff = u32::from(max - min);
    if diff == 0 {
        return (0, max);
    }
    (((diff * 255 * RECIP[max as usize] + (1 << 19)) >> 20) as u8, max)
}

/// Hue in half degrees (0..=179).
#[inline]
fn hue(r: u8, g: u8, b: u8) -> u8 {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let diff = u32::from(max - min);
    if diff == 0 {
        return 0;
    }
    let recip = RECIP[diff as usize] as i32;
    let (ri, gi, bi) = (i32::from(r), i32::from(g), i32::from(b));
    // 30·(x / diff) + sector offset, x in [-diff, diff].
    let (x, offset) = if max == r {
        (gi - bi, 0)
    } else if max == g {
        (bi - ri, 60)
    } else {
        (ri - gi, 120)
    };
    let mut h = offset + ((30 * x * recip) >> 20);
    if h < 0 {
        h += 180;
    }
    (h % 180) as u8
}

/// Converts one RGB pixel to OpenCV-style HSV, for tools that pick ranges.
pub fn rgb_to_hsv(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let hsv = Hsv::from_rgb(r, g, b);
    (hsv.h, hsv.s, hsv.v)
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

    /// The two boxes share at least one pixel.
    pub fn intersects(self, other: Self) -> bool {
        self.x0 <= other.x1 && other.x0 <= self.x1 && self.y0 <= other.y1 && other.y0 <= self.y1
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

    /// Bounding box of the set pixels inside `roi`.
    pub fn bounding_box_in(&self, roi: Roi) -> Option<Roi> {
        let mut out: Option<Roi> = None;
        for y in roi.y0..=roi.y1 {
            let row = &self.data[y * self.width + roi.x0..=y * self.width + roi.x1];
            let Some(first) = row.iter().position(|&b| b != 0) else {
                continue;
            };
            let last = row.iter().rposition(|&b| b != 0).unwrap_or(first);
            grow_roi(&mut out, first + roi.x0, y);
            grow_roi(&mut out, last + roi.x0, y);
        }
        out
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
        if scratch.len() != self.data.len() {
            scratch.clear();
            scratch.resize(self.data.len(), 0);
        }
        // The column pass reads `radius` rows above and below the ROI.
        let (c0, c1) = (roi.y0.saturating_sub(radius), (roi.y1 + radius).min(self.height - 1));
        for y in c0..=c1 {
            let r = y * w + roi.x0..=y * w + roi.x1;
            scratch[r.clone()].copy_from_slice(&self.data[r]);
        }
        // Rows: data -> scratch, with a running count along the row.
        for y in roi.y0..=roi.y1 {
            let row = &self.data[y * w..(y + 1) * w];
            let out = &mut scratch[y * w..(y + 1) * w];
            let a0 = roi.x0.saturating_sub(radius);
            let b0 = (roi.x0 + radius).min(w - 1);
            let mut set: usize = row[a0..=b0].iter().map(|&v| usize::from(v != 0)).sum();
            let mut full = b0 - a0 + 1;
            for x in roi.x0..=roi.x1 {
                out[x] = if erode { u8::from(set == full) } else { u8::from(set > 0) };
                if x >= radius && x - radius >= a0 {
                    set -= usize::from(row[x - radius] != 0);
                    full -= 1;
                }
                if x + radius + 1 < w {
                    set += usize::from(row[x + radius + 1] != 0);
                    full += 1;
                }
            }
        }
        // Columns: scratch -> data, with running counts per column, walking
        // row by row so memory is read in order.
        let h = self.height;
        let cols = roi.x1 - roi.x0 + 1;
        let mut set = vec![0u16; cols];
        let a0 = roi.y0.saturating_sub(radius);
        let b0 = (roi.y0 + radius).min(h - 1);
        for y in a0..=b0 {
            let row = &scratch[y * w + roi.x0..=y * w + roi.x1];
            for (c, &v) in set.iter_mut().zip(row) {
                *c += u16::from(v != 0);
            }
        }
        let mut full = (b0 - a0 + 1) as u16;
        for y in roi.y0..=roi.y1 {
            let out = &mut self.data[y * w + roi.x0..=y * w + roi.x1];
            if erode {
                for (o, &c) in out.iter_mut().zip(&set) {
                    *o = u8::from(c == full);
                }
            } else {
                for (o, &c) in out.iter_mut().zip(&set) {
                    *o = u8::from(c > 0);
                }
            }
            // Slide the window down by one row.
            if y >= radius && y - radius >= a0 {
                let row = &scratch[(y - radius) * w + roi.x0..=(y - radius) * w + roi.x1];
                for (c, &v) in set.iter_mut().zip(row) {
                    *c -= u16::from(v != 0);
                }
                full -= 1;
            }
            let inn = y + radius + 1;
            if inn < h {
                let row = &scratch[inn * w + roi.x0..=inn * w + roi.x1];
                for (c, &v) in set.iter_mut().zip(row) {
                    *c += u16::from(v != 0);
                }
                full += 1;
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
                    for q in neighbours8(p, w, roi) {
                        if self.data[q] != 0 && seen[q] == 0 {
                            seen[q] = 1;
                            stack.push(q);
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

    /// Grows the set pixels of the mask, 8-connected within `roi`, into every pixel that
    /// `admit` takes (by index), as far as such pixels connect to them.
    pub fn grow_into(&mut self, roi: Roi, stack: &mut Vec<usize>, admit: impl Fn(usize) -> bool) {
        let w = self.width;
        stack.clear();
        stack.extend((roi.y0..=roi.y1).flat_map(|y| (roi.x0..=roi.x1).map(move |x| y * w + x)).filter(|&i| self.data[i] != 0));
        while let Some(p) = stack.pop() {
            for q in neighbours8(p, w, roi) {
                if self.data[q] == 0 && admit(q) {
                    self.data[q] = 1;
                    stack.push(q);
                }
            }
        }
    }
}

/// The indices of pixel `p`'s 8-neighbours that lie within `roi`, in an image `width` wide.
fn neighbours8(p: usize, width: usize, roi: Roi) -> impl Iterator<Item = usize> {
    let (x, y) = (p % width, p / width);
    let xs = x.saturating_sub(1).max(roi.x0)..=(x + 1).min(roi.x1);
    (y.saturating_sub(1).max(roi.y0)..=(y + 1).min(roi.y1)).flat_map(move |ny| xs.clone().map(move |nx| ny * width + nx)).filter(move |&q| q != p)
}

/// What one classification pass found.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ClassStats {
    pub object_px: usize,
    pub marker_px: usize,
    pub occluder_px: usize,
    pub object_roi: Option<Roi>,
    pub occluder_roi: Option<Roi>,
    pub marker_roi: Option<Roi>,
    /// Marker centroid (pixels), when any marker pixel was seen.
    pub marker_centroid: Option<(f64, f64)>,
}

fn grow_roi(roi: &mut Option<Roi>, x: usize, y: usize) {
    match roi {
        None => *roi = Some(Roi { x0: x, y0: y, x1: x, y1: y }),
        Some(r) => {
            r.x0 = r.x0.min(x);
            r.x1 = r.x1.max(x);
            r.y1 = y;
        }
    }
}

/// Classifies every pixel against the object, marker and occluder ranges in
/// one pass, converting each pixel to HSV once. A pixel belongs to the first
/// class that matches: object, then marker, then occluder.
#[allow(clippy::too_many_arguments)] // three masks in, one pass over the image
pub fn classify(
    rgb: &[u8],
    width: usize,
    object: &HsvRange,
    marker: Option<&HsvRange>,
    occluder: Option<&HsvRange>,
    object_mask: &mut Mask,
    marker_mask: &mut Mask,
    occluder_mask: &mut Mask,
) -> ClassStats {
    // An absent range matches nothing: v_min > v_max is never satisfied.
    const NEVER: HsvRange = HsvRange { h_min: 0, h_max: 0, s_min: 0, s_max: 0, v_min: 255, v_max: 0 };
    let marker = marker.unwrap_or(&NEVER);
    let occluder = occluder.unwrap_or(&NEVER);
    let mut stats = ClassStats::default();
    let (mut mx, mut my) = (0usize, 0usize);
    let mut max_row = vec![0u8; width];
    let mut diff_row = vec![0u8; width];
    let mut candidate = vec![0u8; width];
    for (y, row) in rgb.chunks_exact(3 * width).enumerate() {
        let base = y * width;
        // Three simple passes that the compiler vectorises: max and max − min,
        // then the saturation/value tests; only the few candidates that pass
        // them pay for the hue.
        for ((px, m), d) in row.chunks_exact(3).zip(&mut max_row).zip(&mut diff_row) {
            let max = px[0].max(px[1]).max(px[2]);
            *m = max;
            *d = max - px[0].min(px[1]).min(px[2]);
        }
        for ((c, &m), &d) in candidate.iter_mut().zip(&max_row).zip(&diff_row) {
            *c = u8::from(object.contains_max_diff(m, d))
                | (u8::from(marker.contains_max_diff(m, d)) << 1)
                | (u8::from(occluder.contains_max_diff(m, d)) << 2);
        }
        let (obj_row, mark_row, occ_row) = (
            &mut object_mask.data[base..base + width],
            &mut marker_mask.data[base..base + width],
            &mut occluder_mask.data[base..base + width],
        );
        obj_row.fill(0);
        mark_row.fill(0);
        occ_row.fill(0);
        let mut row_obj: Option<(usize, usize)> = None;
        let mut row_occ: Option<(usize, usize)> = None;
        let mut row_mark: Option<(usize, usize)> = None;
        for (x, &c) in candidate.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let (r, g, b) = (row[3 * x], row[3 * x + 1], row[3 * x + 2]);
            let h = hue(r, g, b);
            if c & 1 != 0 && object.contains_hue(h) {
                obj_row[x] = 1;
                stats.object_px += 1;
                row_obj = Some(row_obj.map_or((x, x), |(a, _)| (a, x)));
            } else if c & 2 != 0 && marker.contains_hue(h) {
                mark_row[x] = 1;
                stats.marker_px += 1;
                row_mark = Some(row_mark.map_or((x, x), |(a, _)| (a, x)));
                mx += x;
                my += y;
            } else if c & 4 != 0 && occluder.contains_hue(h) {
                occ_row[x] = 1;
                stats.occluder_px += 1;
                row_occ = Some(row_occ.map_or((x, x), |(a, _)| (a, x)));
            }
        }
        if let Some((a, b)) = row_obj {
            grow_roi(&mut stats.object_roi, a, y);
            grow_roi(&mut stats.object_roi, b, y);
        }
        if let Some((a, b)) = row_occ {
            grow_roi(&mut stats.occluder_roi, a, y);
            grow_roi(&mut stats.occluder_roi, b, y);
        }
        if let Some((a, b)) = row_mark {
            grow_roi(&mut stats.marker_roi, a, y);
            grow_roi(&mut stats.marker_roi, b, y);
        }
    }
    if stats.marker_px > 0 {
        let n = stats.marker_px as f64;
        stats.marker_centroid = Some((mx as f64 / n, my as f64 / n));
    }
    stats
}
