//! Proposing a colour threshold from a region of a recorded frame
//! (`shapeservo camera tune`).
//!
//! The user draws a box around the object (or the marker, or the occluder) in one
//! frame. Inside it, the pixels with depth that are coloured enough to have a hue
//! (saturation and value above [`MIN_S`] and [`MIN_V`]) vote for their hue; the most
//! voted hue, smoothed over ±3 bins, is the class's colour. The pixels within ±15 bins
//! (±30°) of it are the class, and the range spans their 1st to 99th percentile of hue,
//! widened by 2 bins, and their 1st percentile of saturation and value less 15, up to
//! 255. The proposal reports how much of the box it covers and how many pixels outside
//! the box it also takes, so that a range that is too wide shows before it is used, and
//! [`mask_images`] draws it for the eye.

use image::{GrayImage, Luma, Rgb, RgbImage};

use crate::CameraError;
use crate::frame::RgbdFrame;
use crate::mask::{Hsv, HsvRange, Roi};

/// Below this saturation a pixel is grey: its hue is noise.
pub const MIN_S: u8 = 40;
/// Below this value a pixel is black: its hue is noise.
pub const MIN_V: u8 = 30;
/// How far from the peak hue a pixel still belongs to the class (hue bins of 2°).
const CLUSTER_HALF_WIDTH: i32 = 15;
/// The fewest class pixels a proposal is made from.
const MIN_PIXELS: usize = 20;

/// A proposed range and what it takes in the frame it came from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Proposal {
    /// The range, in the camera config's `HsvRange` form.
    pub hsv: HsvRange,
    /// Pixels in the region with depth.
    pub region_pixels: usize,
    /// Of those, the ones the range takes.
    pub matched_in_region: usize,
    /// Pixels outside the region the range also takes.
    pub matched_outside: usize,
    /// Pixels outside the region.
    pub outside_pixels: usize,
}

impl Proposal {
    /// Share of the region's pixels with depth that the range takes.
    pub fn region_coverage(&self) -> f64 {
        self.matched_in_region as f64 / self.region_pixels.max(1) as f64
    }
}

/// Circular distance-signed offset of hue `h` from `centre`, in −90..90 bins.
fn hue_offset(h: u8, centre: i32) -> i32 {
    (i32::from(h) - centre + 270).rem_euclid(180) - 90
}

fn percentile(sorted: &[i32], q: f64) -> i32 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Checks `region` against the frame's size.
fn check_region(frame: &RgbdFrame, region: Roi) -> Result<(), CameraError> {
    let (w, h) = (frame.width as usize, frame.height as usize);
    if region.x0 > region.x1 || region.y0 > region.y1 || region.x1 >= w || region.y1 >= h {
        return Err(CameraError::InvalidConfig {
            field: "region",
            reason: format!(
                "({}, {})–({}, {}) is not a box inside the {w} × {h} frame",
                region.x0, region.y0, region.x1, region.y1
            ),
        });
    }
    Ok(())
}

fn inside(region: Roi, x: usize, y: usize) -> bool {
    (region.x0..=region.x1).contains(&x) && (region.y0..=region.y1).contains(&y)
}

fn pixels(frame: &RgbdFrame) -> impl Iterator<Item = (usize, usize, Hsv, bool)> + '_ {
    let w = frame.width as usize;
    frame.rgb.chunks_exact(3).zip(&frame.depth_mm).enumerate().map(move |(i, (c, &d))| {
        (i % w, i / w, Hsv::from_rgb(c[0], c[1], c[2]), d > 0)
    })
}

/// The range of the dominant colour inside `region` (inclusive pixel box) of `frame`.
pub fn propose(frame: &RgbdFrame, region: Roi) -> Result<Proposal, CameraError> {
    frame.validate()?;
    check_region(frame, region)?;
    let coloured: Vec<Hsv> = pixels(frame)
        .filter(|&(x, y, hsv, depth)| depth && inside(region, x, y) && hsv.s >= MIN_S && hsv.v >= MIN_V)
        .map(|(_, _, hsv, _)| hsv)
        .collect();
    let no_colour = || CameraError::InvalidFrame(format!(
        "the region holds fewer than {MIN_PIXELS} coloured pixels with depth: draw it over the object"
    ));
    if coloured.len() < MIN_PIXELS {
        return Err(no_colour());
    }
    let mut votes = [0usize; 180];
    for p in &coloured {
        votes[usize::from(p.h)] += 1;
    }
    let smoothed = |bin: i32| -> usize { (-3..=3).map(|d| votes[(bin + d).rem_euclid(180) as usize]).sum() };
    let peak = (0..180).max_by_key(|&b| (smoothed(b), std::cmp::Reverse(b))).unwrap_or(0);
    let class: Vec<Hsv> = coloured.into_iter().filter(|p| hue_offset(p.h, peak).abs() <= CLUSTER_HALF_WIDTH).collect();
    if class.len() < MIN_PIXELS {
        return Err(no_colour());
    }
    let mut offsets: Vec<i32> = class.iter().map(|p| hue_offset(p.h, peak)).collect();
    let mut s: Vec<i32> = class.iter().map(|p| i32::from(p.s)).collect();
    let mut v: Vec<i32> = class.iter().map(|p| i32::from(p.v)).collect();
    offsets.sort_unstable();
    s.sort_unstable();
    v.sort_unstable();
    let hue_at = |offset: i32| (peak + offset).rem_euclid(180) as u8;
    let hsv = HsvRange {
        h_min: hue_at(percentile(&offsets, 0.01) - 2),
        h_max: hue_at(percentile(&offsets, 0.99) + 2),
        s_min: (percentile(&s, 0.01) - 15).clamp(i32::from(MIN_S), 255) as u8,
        s_max: 255,
        v_min: (percentile(&v, 0.01) - 15).clamp(i32::from(MIN_V), 255) as u8,
        v_max: 255,
    };
    hsv.validate("proposed range")?;
    let mut proposal = Proposal { hsv, region_pixels: 0, matched_in_region: 0, matched_outside: 0, outside_pixels: 0 };
    for (x, y, p, depth) in pixels(frame) {
        let taken = hsv.contains(p);
        if inside(region, x, y) {
            if depth {
                proposal.region_pixels += 1;
                proposal.matched_in_region += usize::from(taken);
            }
        } else {
            proposal.outside_pixels += 1;
            proposal.matched_outside += usize::from(taken);
        }
    }
    Ok(proposal)
}

/// The range's mask of `frame` (white where it matches) and an overlay: the frame
/// darkened, the matched pixels in magenta, and the region's outline in yellow.
pub fn mask_images(frame: &RgbdFrame, range: &HsvRange, region: Option<Roi>) -> (GrayImage, RgbImage) {
    let (w, h) = (frame.width, frame.height);
    let mut mask = GrayImage::new(w, h);
    let mut overlay = RgbImage::new(w, h);
    for (i, c) in frame.rgb.chunks_exact(3).enumerate() {
        let (x, y) = ((i % w as usize) as u32, (i / w as usize) as u32);
        let taken = range.contains_rgb(c[0], c[1], c[2]);
        mask.put_pixel(x, y, Luma([if taken { 255 } else { 0 }]));
        let pixel = if taken { [255, 0, 255] } else { [c[0] / 3, c[1] / 3, c[2] / 3] };
        overlay.put_pixel(x, y, Rgb(pixel));
    }
    if let Some(r) = region {
        for x in r.x0..=r.x1 {
            for y in [r.y0, r.y1] {
                overlay.put_pixel(x as u32, y as u32, Rgb([255, 255, 0]));
            }
        }
        for y in r.y0..=r.y1 {
            for x in [r.x0, r.x1] {
                overlay.put_pixel(x as u32, y as u32, Rgb([255, 255, 0]));
            }
        }
    }
    (mask, overlay)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{FrameMeta, Intrinsics};

    /// A grey 40 × 30 frame with a red patch (hue wrapping through 0) at x 10..20, y 5..15.
    fn frame_with_red_patch() -> RgbdFrame {
        let (w, h) = (40usize, 30usize);
        let mut rgb = vec![128u8; w * h * 3];
        for y in 5..15 {
            for x in 10..20 {
                let i = 3 * (y * w + x);
                // Alternate slightly orange and slightly purple reds.
                let (r, g, b) = if (x + y) % 2 == 0 { (200, 20, 5) } else { (200, 5, 20) };
                rgb[i..i + 3].copy_from_slice(&[r, g, b]);
            }
        }
        let meta = FrameMeta {
            seq: 0,
            timestamp_ns: 0,
            device_timestamp_ns: None,
            width: w as u32,
            height: h as u32,
            intrinsics: Intrinsics::pinhole(50.0, 50.0, 20.0, 15.0),
            depth_scale_m: 0.001,
        };
        RgbdFrame::new(meta, rgb, vec![600; w * h]).unwrap()
    }

    #[test]
    fn a_red_that_wraps_through_zero_gets_a_wrapping_range_that_takes_only_the_patch() {
        let frame = frame_with_red_patch();
        let p = propose(&frame, Roi { x0: 8, y0: 3, x1: 22, y1: 17 }).unwrap();
        assert!(p.hsv.h_min > p.hsv.h_max, "{:?} does not wrap", p.hsv);
        assert_eq!(p.matched_in_region, 100, "{p:?}");
        assert_eq!(p.matched_outside, 0, "{p:?}");
        let (mask, overlay) = mask_images(&frame, &p.hsv, Some(Roi { x0: 8, y0: 3, x1: 22, y1: 17 }));
        assert_eq!(mask.pixels().filter(|l| l.0[0] == 255).count(), 100);
        assert_eq!(overlay.get_pixel(8, 3).0, [255, 255, 0]);
    }

    #[test]
    fn a_grey_region_or_one_outside_the_frame_is_refused() {
        let frame = frame_with_red_patch();
        let err = propose(&frame, Roi { x0: 25, y0: 20, x1: 35, y1: 28 }).unwrap_err();
        assert!(err.to_string().contains("coloured pixels"), "{err}");
        let err = propose(&frame, Roi { x0: 30, y0: 0, x1: 40, y1: 10 }).unwrap_err();
        assert!(err.to_string().contains("not a box inside the 40 × 30 frame"), "{err}");
    }
}
