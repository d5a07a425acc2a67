//! Images to ordered 3D points (§VII-A, Fig. 17): HSV mask, morphology, then a
//! centerline (skeleton, ordered from the gripper), a contour (outer boundary)
//! or a surface (grid), deprojected with hole-robust depth and resampled to N
//! points equidistant in 3D arc length.

use nalgebra::Point3;
use shapeservo_shape::SurfaceFrame;

use crate::config::{ExtractionConfig, ShapeSpec};
use crate::contour::trace_outer;
use crate::frame::RgbdFrame;
use crate::geometry::{interpolate_missing, resample, smooth_closed, smooth_open, DepthSampler, Vertex};
use crate::mask::{classify, Mask, Roi};
use crate::skeleton::{chain, component_paths, extend_end, thin, Padded};
use crate::CameraError;

/// The kind of shape an extraction produced: the `shape` crate's one `ShapeKind`. The
/// extractor makes centerlines, contours and surfaces; a rigid plate is extracted as a
/// surface and fitted with rigid features.
pub use shapeservo_shape::ShapeKind;

/// Where the ordering started.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StartAnchor {
    /// At the gripper marker's centroid (pixel).
    Marker { u: f64, v: f64 },
    /// No marker was seen: the leftmost end (centerline) or the topmost-leftmost
    /// boundary pixel (contour). The order may then differ from frames with a marker.
    Fallback,
    /// Surfaces are ordered by rows and need no anchor.
    Grid,
    /// A surface sampled at the fixed sites of its sheet frame
    /// ([`Extractor::set_surface_frame`]): point i is the same site in every frame.
    Sites,
}

/// What the occlusion check found.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OcclusionReport {
    /// Occluder pixels near the object.
    pub occluder_px: usize,
    /// Object pixels that border an occluder.
    pub object_px_touching: usize,
    /// The first (last) end of the shape ends at an occluder or the image border,
    /// so it may go on out of sight.
    pub hidden_start: bool,
    pub hidden_end: bool,
    /// Gaps bridged in the skeleton, and how many of them an occluder hides.
    pub bridged_gaps: usize,
    pub hidden_gaps: usize,
    /// Skeleton fragments too far from the chain to join it (clutter).
    pub dropped_fragments: usize,
}

/// Why a frame gives no shape. These are results, not errors: a fully hidden
/// object is a normal event that the fusion and the planner handle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Unusable {
    /// Too few object pixels and no occluder near: the object is not in view.
    Absent { object_px: usize },
    /// Too few object pixels and an occluder in view: the object is hidden.
    Hidden { object_px: usize, occluder_px: usize },
    /// The object pixels have no valid depth.
    NoDepth,
    /// Too little of the shape is visible to trust.
    TooOccluded { visible_fraction: f64 },
    /// The mask gave no usable geometry (a single pixel, zero length).
    Degenerate,
}

/// An extracted shape: N ordered points, which of them the camera saw, and the
/// dense visible 3D points that registration matches against a prior.
#[derive(Debug, Clone, PartialEq)]
pub struct ExtractedShape {
    pub kind: ShapeKind,
    pub points: Vec<Point3<f64>>,
    pub visible: Vec<bool>,
    /// Image position of each point (sub-pixel), for display and checks.
    pub pixels: Vec<[f64; 2]>,
    /// Dense 3D polylines of the visible parts, in shape order: one per run of
    /// seen pixels.
    pub observed: Vec<ObservedRun>,
    pub occlusion: OcclusionReport,
    pub start: StartAnchor,
    /// For each point: hidden, and by nothing but the robot's own gripper or the object
    /// itself (no occluder pixel near it that is not the gripper's). Such a point's
    /// whereabouts are known from its seen neighbours; one hidden by an occluder may be
    /// anywhere the occluder covers. Always false for a visible point.
    pub self_occluded: Vec<bool>,
}

/// One run of seen points. An end that borders a hidden part (an occluder,
/// the image border) is `cut`: the object goes on past it.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservedRun {
    pub points: Vec<Point3<f64>>,
    pub cut_at_start: bool,
    pub cut_at_end: bool,
}

/// Inputs of registering a partial observation to a prior shape.
#[derive(Debug, Clone, Copy)]
pub struct RegistrationInput<'a> {
    pub kind: ShapeKind,
    /// The extraction's own N points and their visibility.
    pub points: &'a [Point3<f64>],
    pub visible: &'a [bool],
    /// Dense visible 3D polylines, in shape order.
    pub observed: &'a [ObservedRun],
    /// Point i of the extraction is the same site of the object as point i of a prior
    /// (a surface sampled at fixed sites), so a seen point can be taken as it was measured.
    pub fixed_sites: bool,
}

impl ExtractedShape {
    /// Every point seen and nothing cut off by an occluder or the border.
    pub fn is_fully_visible(&self) -> bool {
        let o = &self.occlusion;
        self.visible.iter().all(|&v| v)
            && !o.hidden_start
            && !o.hidden_end
            && o.hidden_gaps == 0
            && (self.kind == ShapeKind::Centerline || o.object_px_touching == 0)
    }

    pub fn visible_fraction(&self) -> f64 {
        if self.visible.is_empty() {
            return 0.0;
        }
        self.visible.iter().filter(|&&v| v).count() as f64 / self.visible.len() as f64
    }

    pub fn registration_input(&self) -> RegistrationInput<'_> {
        RegistrationInput {
            kind: self.kind,
            points: &self.points,
            visible: &self.visible,
            observed: &self.observed,
            fixed_sites: self.start == StartAnchor::Sites,
        }
    }
}

/// The result of one frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Extraction {
    Usable(ExtractedShape),
    Unusable(Unusable),
}

/// Changes whenever a change to the extraction changes what it makes of a frame, so that
/// what is cached under the camera edge's configuration (trained models) is not reused
/// across it. 2: sheets fitted through the gripper point, and sites hidden by the share of
/// their support an occluder covers.
pub const EXTRACTION_REVISION: u32 = 2;

/// The largest closing radius used to bridge a cut under the gripper marker.
const MAX_MARKER_BRIDGE_PX: usize = 40;

/// Reusable extractor: holds the config and the scratch buffers, so a frame
/// allocates little.
#[derive(Debug)]
pub struct Extractor {
    config: ExtractionConfig,
    object: Mask,
    marker: Mask,
    occluder: Mask,
    /// The robot's gripper: the marker and the pixels of the (grown) occluder mask connected
    /// to it that are not of the occluder's colour (the wrist, which only its depth marks).
    gripper: Mask,
    /// The object mask closed around the gripper marker (contours).
    bridge: Mask,
    scratch: Vec<u8>,
    seen: Vec<u8>,
    stack: Vec<usize>,
    padded: Padded,
    candidates: Vec<usize>,
    deletions: Vec<usize>,
    dist: Vec<i32>,
    parent: Vec<usize>,
    depth_buf: Vec<u16>,
    points_buf: Vec<Point3<f64>>,
    /// Surfaces: sample the sheet at the fixed sites of this frame instead of along image
    /// rows (see [`Extractor::set_surface_frame`]).
    surface_frame: Option<SurfaceFrame>,
}

impl Extractor {
    pub fn new(config: ExtractionConfig) -> Result<Self, CameraError> {
        config.validate()?;
        Ok(Self {
            config,
            object: Mask::new(0, 0),
            marker: Mask::new(0, 0),
            occluder: Mask::new(0, 0),
            gripper: Mask::new(0, 0),
            bridge: Mask::new(0, 0),
            scratch: Vec::new(),
            seen: Vec::new(),
            stack: Vec::new(),
            padded: Padded::default(),
            candidates: Vec::new(),
            deletions: Vec::new(),
            dist: Vec::new(),
            parent: Vec::new(),
            depth_buf: Vec::new(),
            points_buf: Vec::new(),
            surface_frame: None,
        })
    }

    /// Samples surfaces at the `rows × cols` sites of `frame` (the feature spec's sheet
    /// frame) from now on: at each site (x', y'), the height z' of a local plane fitted to
    /// the seen sheet's points around it, with weights that fall smoothly to zero at the
    /// edge of the support, so that a point entering or leaving it moves the height only a
    /// little (where the sheet has drawn back from a site, its plane nearby is extended to
    /// it). A site is hidden when an occluder covers the site itself and the seen points do
    /// not surround it, when an occluder other than the robot's gripper lies within half a
    /// site spacing of it, or when no seen points are near. Along image rows (the default) a sheet seen obliquely gives
    /// rows that shrink to slivers at the silhouette's tips, and every sample moves with
    /// the silhouette's pixels; at fixed sites a sample changes only where the sheet moves.
    pub fn set_surface_frame(&mut self, frame: Option<SurfaceFrame>) {
        self.surface_frame = frame;
    }

    pub fn config(&self) -> &ExtractionConfig {
        &self.config
    }

    /// The cleaned object mask of the last frame (for display and tests).
    pub fn object_mask(&self) -> &Mask {
        &self.object
    }

    /// The occluder mask of the last frame, grown by `adjacency_px`.
    pub fn occluder_mask(&self) -> &Mask {
        &self.occluder
    }

    fn sampler(&self) -> DepthSampler {
        DepthSampler {
            radius: self.config.depth_window_radius_px,
            max_radius: self.config.depth_window_max_radius_px,
            min_depth_m: self.config.min_depth_m,
            max_depth_m: self.config.max_depth_m,
        }
    }

    /// Extracts the configured shape from one frame. Errors are about the
    /// frame itself (sizes, intrinsics); an object that cannot be seen is an
    /// `Ok(Extraction::Unusable(..))`.
    pub fn extract(&mut self, frame: &RgbdFrame) -> Result<Extraction, CameraError> {
        frame.validate()?;
        let (w, h) = (frame.width as usize, frame.height as usize);
        for m in [&mut self.object, &mut self.marker, &mut self.occluder, &mut self.gripper, &mut self.bridge] {
            if m.width != w || m.height != h {
                *m = Mask::new(w, h);
            }
        }
        let cfg = self.config.clone();
        let stats = classify(
            &frame.rgb,
            w,
            &cfg.object,
            cfg.marker.as_ref(),
            cfg.occluder.hsv.as_ref(),
            &mut self.object,
            &mut self.marker,
            &mut self.occluder,
        );

        let Some(raw_roi) = stats.object_roi else {
            return Ok(Extraction::Unusable(absent_or_hidden(0, stats.occluder_px)));
        };
        let grow = 2 * (cfg.open_radius_px + cfg.close_radius_px) + 1;
        let roi = raw_roi.grown(grow, w, h);
        self.object.open(cfg.open_radius_px, roi, &mut self.scratch);
        self.object.close(cfg.close_radius_px, roi, &mut self.scratch);
        self.object.remove_small_components(cfg.min_component_px, roi, &mut self.stack, &mut self.seen);
        let object_px = count_in(&self.object, roi);
        if object_px < cfg.min_object_px {
            return Ok(Extraction::Unusable(absent_or_hidden(object_px, stats.occluder_px)));
        }
        let Some(roi) = self.object.bounding_box_in(roi) else {
            return Ok(Extraction::Unusable(absent_or_hidden(0, stats.occluder_px)));
        };

        // Occluders only matter where they touch the object: its box, grown
        // by the adjacency distance (gaps lie inside the box already).
        let adjacency = cfg.occluder.adjacency_px;
        let near = roi.grown(2 * adjacency + 2, w, h);
        // At fixed sites, an occluder over a part of the sheet that no seen pixel reaches
        // still hides the sites there.
        let near = match (&cfg.shape, &self.surface_frame) {
            (ShapeSpec::Surface { rows, cols }, Some(sheet)) => sites_box(sheet, *rows, *cols, frame, w, h).map_or(near, |b| near.union(b)),
            _ => near,
        };
        clear_outside(&mut self.occluder, stats.occluder_roi, near);
        self.mark_depth_occluders(frame, near);
        let occluder_px = count_in(&self.occluder, near);
        if occluder_px > 0 {
            self.occluder.dilate(adjacency, near, &mut self.scratch);
        }
        self.mark_gripper(frame, near);
        let mut report = OcclusionReport {
            occluder_px,
            object_px_touching: if occluder_px > 0 { count_both(&self.object, &self.occluder, roi) } else { 0 },
            ..OcclusionReport::default()
        };

        let anchor = if stats.marker_px >= cfg.min_marker_px { stats.marker_centroid } else { None };
        let shape = cfg.shape;
        let result = match shape {
            ShapeSpec::Centerline { num_points } => self.centerline(frame, roi, anchor, num_points, &mut report)?,
            ShapeSpec::Contour { num_points } => {
                let marker = anchor.and(stats.marker_roi).map(|r| (r, stats.marker_px));
                self.contour(frame, roi, anchor, marker, num_points, &mut report)?
            }
            ShapeSpec::Surface { rows, cols } => {
                let grasp = if cfg.grasp_at_marker && self.surface_frame.is_some() { self.grasp_point(frame, near) } else { None };
                self.surface(frame, roi, near, rows, cols, grasp, &mut report)?
            }
        };
        let Some(mut extracted) = result else {
            return Ok(Extraction::Unusable(Unusable::Degenerate));
        };
        if let Extraction::Usable(s) = &mut extracted
            && s.start != StartAnchor::Sites
        {
            // Fixed sites set their own (half a site spacing clear of any occluder); a
            // point of another shape is self-occluded with no occluder pixel but the
            // gripper's within twice the occluder adjacency of it.
            let clearance = (2 * adjacency).max(1) as f64;
            s.self_occluded =
                s.visible.iter().zip(&s.pixels).map(|(&v, p)| !v && p.iter().all(|c| c.is_finite()) && !self.external_within(p[0], p[1], clearance)).collect();
        }
        if let Extraction::Usable(s) = &extracted {
            let fraction = s.visible_fraction();
            if fraction < self.config.min_visible_fraction {
                return Ok(Extraction::Unusable(Unusable::TooOccluded { visible_fraction: fraction }));
            }
        }
        Ok(extracted)
    }

    /// Pixels clearly in front of the object next to them are occluders too
    /// (§VII-A's cardboard may have any colour; a hand has none we know). The
    /// test is local: a pixel is compared with the nearest object depths
    /// around it (a min filter of the object's depth), so the table in front
    /// of an object lying on it is not mistaken for an occluder.
    fn mark_depth_occluders(&mut self, frame: &RgbdFrame, near: Roi) {
        let Some(step_m) = self.config.occluder.min_depth_step_m else {
            return;
        };
        let w = frame.width as usize;
        let lo = (self.config.min_depth_m / frame.depth_scale_m).ceil().max(1.0) as u16;
        let step = (step_m / frame.depth_scale_m).round().max(1.0) as u32;
        let radius = self.config.occluder.adjacency_px + 2;
        let (rw, rh) = (near.x1 - near.x0 + 1, near.y1 - near.y0 + 1);
        // Object depth, no-object = MAX, then a separable min filter.
        let mut depth = vec![u16::MAX; rw * rh];
        for y in 0..rh {
            for x in 0..rw {
                let i = (near.y0 + y) * w + near.x0 + x;
                let d = frame.depth_mm[i];
                if self.object.data[i] != 0 && d >= lo {
                    depth[y * rw + x] = d;
                }
            }
        }
        // Nearest object depth within `radius` along rows, then along columns:
        // two linear scans each way instead of a windowed minimum.
        let mut rows = vec![u16::MAX; rw * rh];
        for y in 0..rh {
            nearest_within(&depth[y * rw..(y + 1) * rw], &mut rows[y * rw..(y + 1) * rw], radius);
        }
        let mut column = vec![u16::MAX; rh];
        let mut local_col = vec![u16::MAX; rh];
        let mut local = vec![u16::MAX; rw * rh];
        for x in 0..rw {
            for y in 0..rh {
                column[y] = rows[y * rw + x];
            }
            nearest_within(&column, &mut local_col, radius);
            for y in 0..rh {
                local[y * rw + x] = local_col[y];
            }
        }
        for y in 0..rh {
            for x in 0..rw {
                let reference = local[y * rw + x];
                if reference == u16::MAX {
                    continue;
                }
                let i = (near.y0 + y) * w + near.x0 + x;
                let d = frame.depth_mm[i];
                if d >= lo && u32::from(d) + step < u32::from(reference) && self.object.data[i] == 0 && self.marker.data[i] == 0 {
                    self.occluder.data[i] = 1;
                }
            }
        }
    }

    /// Whether an occluder pixel lies within `radius_px` of pixel (u, v).
    fn occluder_within(&self, u: f64, v: f64, radius_px: f64) -> bool {
        any_within(u, v, radius_px, |x, y| self.occluder.get_signed(x, y))
    }

    /// Whether an occluder pixel that is not the gripper's lies within `radius_px` of
    /// pixel (u, v).
    fn external_within(&self, u: f64, v: f64, radius_px: f64) -> bool {
        any_within(u, v, radius_px, |x, y| self.occluder.get_signed(x, y) && !self.gripper.get_signed(x, y))
    }

    /// Marks the gripper within `near`: the marker's pixels, and the pixels of the occluder
    /// mask, grown by `adjacency_px`, connected to them (8-neighbours) that are not of the
    /// occluder's colour. The wrist above the marker is in front of the object and so
    /// marked an occluder by its depth, but only where the object is near it in the image:
    /// grown, it bridges the gap to the marker. It is the robot's own, and what it hides
    /// lies next to the grasp, not anywhere. A coloured occluder's own pixels never count
    /// as the gripper, even where they touch it; an uncoloured occluder that touches the
    /// wrist in the image does.
    fn mark_gripper(&mut self, frame: &RgbdFrame, near: Roi) {
        let w = self.gripper.width;
        self.gripper.data.fill(0);
        for y in near.y0..=near.y1 {
            let row = y * w + near.x0..=y * w + near.x1;
            self.gripper.data[row.clone()].copy_from_slice(&self.marker.data[row]);
        }
        let colour = self.config.occluder.hsv;
        let coloured = |i: usize| colour.is_some_and(|c| c.contains_rgb(frame.rgb[3 * i], frame.rgb[3 * i + 1], frame.rgb[3 * i + 2]));
        let occluder = &self.occluder;
        self.gripper.grow_into(near, &mut self.stack, |j| occluder.data[j] != 0 && !coloured(j));
    }

    /// The gripper point, where the gripper holds the object: the centre of the marker
    /// sphere fitted to its pixels within `near` that have depth
    /// ([`crate::calibration::locate_marker`]'s fit). None when fewer than `min_marker_px`
    /// of them are seen, or they fit no sphere.
    fn grasp_point(&self, frame: &RgbdFrame, near: Roi) -> Option<Point3<f64>> {
        let cfg = &self.config;
        let w = self.marker.width;
        let mut pixels = Vec::new();
        for y in near.y0..=near.y1 {
            for x in near.x0..=near.x1 {
                let i = y * w + x;
                let z = f64::from(frame.depth_mm[i]) * frame.depth_scale_m;
                if self.marker.data[i] != 0 && frame.depth_mm[i] != 0 && (cfg.min_depth_m..=cfg.max_depth_m).contains(&z) {
                    pixels.push((x as f64, y as f64, z));
                }
            }
        }
        crate::calibration::marker_centre(&frame.intrinsics, &pixels, cfg.min_marker_px, cfg.marker_radius_m).ok()
    }

    fn near_occluder_or_border(&self, p: (usize, usize)) -> bool {
        let a = self.config.occluder.adjacency_px.max(1);
        let (w, h) = (self.object.width, self.object.height);
        self.occluder.get(p.0, p.1) || p.0 < a || p.1 < a || p.0 + a >= w || p.1 + a >= h
    }

    fn centerline(
        &mut self,
        frame: &RgbdFrame,
        roi: Roi,
        anchor: Option<(f64, f64)>,
        num_points: usize,
        report: &mut OcclusionReport,
    ) -> Result<Option<Extraction>, CameraError> {
        let cfg = self.config.clone();
        self.padded.load(&self.object, roi);
        let skeleton = thin(&mut self.padded, &mut self.candidates, &mut self.deletions);
        let fragments = component_paths(&self.padded, &skeleton, cfg.min_fragment_px, &mut self.dist, &mut self.parent);
        if fragments.is_empty() {
            return Ok(None);
        }
        // Without a marker, the leftmost end starts the path: stable for the
        // usual camera view of a cable hanging from the gripper.
        let start_point = anchor.unwrap_or((-1e9, 0.0));
        let (mut path, bridges, dropped) = chain(fragments, start_point, cfg.max_gap_px);
        report.dropped_fragments = dropped;
        report.bridged_gaps = bridges.len();
        // Thinning shortens each end by about half the width: walk the ends back out.
        let width_guess = (count_in(&self.object, roi) as f64 / path.len().max(1) as f64).ceil() as usize;
        let look_back = 6usize;
        let before = path.len();
        extend_end(&mut path, &self.object, look_back, width_guess + 2);
        path.reverse();
        let tail_added = path.len() - before;
        extend_end(&mut path, &self.object, look_back, width_guess + 2);
        let head_added = path.len() - before - tail_added;
        path.reverse();
        // Bridges were indexed before the head grew.
        let bridges: Vec<_> = bridges.into_iter().map(|mut b| {
            b.after += head_added;
            b
        }).collect();

        let (Some(&first), Some(&last)) = (path.first(), path.last()) else {
            return Ok(None);
        };
        report.hidden_start = self.near_occluder_or_border(first);
        report.hidden_end = self.near_occluder_or_border(last);

        // Dense vertices, with straight bridges over the gaps.
        let sampler = self.sampler();
        let mut vertices = Vec::with_capacity(path.len() + 64);
        let mut has_depth = Vec::with_capacity(path.len() + 64);
        let mut bridge_iter = bridges.iter().peekable();
        for (i, &(x, y)) in path.iter().enumerate() {
            let z = sampler.depth_m(frame, &self.object, x, y, &mut self.depth_buf);
            let (xf, yf) = (x as f64, y as f64);
            vertices.push(Vertex {
                point: z.map_or(Point3::origin(), |z| frame.intrinsics.deproject(xf, yf, z)),
                pixel: [xf, yf],
                visible: true,
            });
            has_depth.push(z.is_some());
            if bridge_iter.peek().is_some_and(|b| b.after == i) {
                let Some(b) = bridge_iter.next() else { break };
                let Some(&(nx, ny)) = path.get(i + 1) else { break };
                let hidden = self.segment_hidden((x, y), (nx, ny));
                if hidden {
                    report.hidden_gaps += 1;
                }
                let steps = (b.length_px / 2.0).ceil() as usize;
                for k in 1..steps {
                    let t = k as f64 / steps as f64;
                    vertices.push(Vertex {
                        point: Point3::origin(),
                        pixel: [xf + (nx as f64 - xf) * t, yf + (ny as f64 - yf) * t],
                        visible: !hidden,
                    });
                    has_depth.push(false);
                }
            }
        }
        offset_along_rays(&mut vertices, &has_depth, self.config.surface_offset_m);
        if !interpolate_missing(&mut vertices, &has_depth, false) {
            return Ok(Some(Extraction::Unusable(Unusable::NoDepth)));
        }
        smooth_open(&mut vertices, cfg.smoothing_half_window, &mut self.points_buf);
        let observed = visible_runs(&vertices, report.hidden_start, report.hidden_end, false);
        let Some(resampled) = resample(&vertices, num_points, false) else {
            return Ok(None);
        };
        Ok(Some(Extraction::Usable(finish(
            ShapeKind::Centerline,
            resampled,
            observed,
            *report,
            anchor.map_or(StartAnchor::Fallback, |(u, v)| StartAnchor::Marker { u, v }),
        ))))
    }

    /// A gap is hidden when the straight line across it passes over an occluder.
    fn segment_hidden(&self, a: (usize, usize), b: (usize, usize)) -> bool {
        let (dx, dy) = (b.0 as f64 - a.0 as f64, b.1 as f64 - a.1 as f64);
        let steps = dx.abs().max(dy.abs()).ceil() as usize;
        (0..=steps).any(|k| {
            let t = if steps == 0 { 0.0 } else { k as f64 / steps as f64 };
            let x = (a.0 as f64 + dx * t).round() as usize;
            let y = (a.1 as f64 + dy * t).round() as usize;
            self.occluder.get(x, y)
        })
    }

    fn contour(
        &mut self,
        frame: &RgbdFrame,
        roi: Roi,
        anchor: Option<(f64, f64)>,
        marker: Option<(Roi, usize)>,
        num_points: usize,
        report: &mut OcclusionReport,
    ) -> Result<Option<Extraction>, CameraError> {
        let cfg = self.config.clone();
        let (w, h) = (self.object.width, self.object.height);
        // Trace object ∪ occluder, so the boundary runs around what hides the
        // object; the occluder's part of it is marked not visible.
        let mut trace_roi = roi.grown(cfg.occluder.adjacency_px + 1, w, h);
        let marker = marker.filter(|(m, _)| m.intersects(trace_roi));
        if let Some((m, _)) = marker {
            // The bridge may reach past the cut object's own box.
            trace_roi = trace_roi.union(m.grown(1, w, h));
        }
        let mut union = self.object.clone();
        for y in trace_roi.y0..=trace_roi.y1 {
            for x in trace_roi.x0..=trace_roi.x1 {
                let i = y * w + x;
                union.data[i] |= self.occluder.data[i];
            }
        }
        // The gripper holds the object where its marker is, and a loop pinched
        // by it is cut there in the mask: the outer boundary of the cut ring
        // would run out along its outside and back along its inside. The
        // marker pixels that bridge the cut (those inside the closing of the
        // object by the marker's size) join the traced set and count as seen;
        // a marker beside the object adds nothing, so the outline keeps no
        // bulge of it. Their depth is that of the object pixels near them, or
        // interpolated along the boundary.
        if let Some((marker_roi, marker_px)) = marker {
            let radius = ((marker_px as f64 / std::f64::consts::PI).sqrt().ceil() as usize + 1).min(MAX_MARKER_BRIDGE_PX);
            let region = marker_roi.grown(2 * radius + 1, w, h);
            // The closing reads `radius` pixels around its region.
            let read = region.grown(radius, w, h);
            for y in read.y0..=read.y1 {
                let row = y * w + read.x0..=y * w + read.x1;
                self.bridge.data[row.clone()].copy_from_slice(&self.object.data[row]);
            }
            self.bridge.close(radius, region, &mut self.scratch);
            let closed = &self.bridge;
            for y in marker_roi.y0..=marker_roi.y1 {
                for x in marker_roi.x0..=marker_roi.x1 {
                    let i = y * w + x;
                    if self.marker.data[i] != 0 && closed.data[i] != 0 && self.occluder.data[i] == 0 {
                        union.data[i] = 1;
                    }
                }
            }
        }
        self.padded.load(&union, trace_roi);
        let Some(start) = self.best_component_start() else {
            return Ok(None);
        };
        let boundary = trace_outer(&self.padded, start);
        if boundary.len() < 3 {
            return Ok(None);
        }
        let sampler = self.sampler();
        let mut vertices = Vec::with_capacity(boundary.len());
        let mut has_depth = Vec::with_capacity(boundary.len());
        for &local in &boundary {
            let (x, y) = self.padded.to_image(local);
            // A traced pixel is object, occluder or a bridging marker pixel.
            let seen = !self.occluder.get(x, y);
            let z = if seen { sampler.depth_m(frame, &self.object, x, y, &mut self.depth_buf) } else { None };
            let (xf, yf) = (x as f64, y as f64);
            vertices.push(Vertex {
                point: z.map_or(Point3::origin(), |z| frame.intrinsics.deproject(xf, yf, z)),
                pixel: [xf, yf],
                visible: seen,
            });
            has_depth.push(z.is_some());
        }
        // Fixed start: the boundary pixel nearest the gripper marker.
        let start_anchor = match anchor {
            Some((u, v)) => {
                let nearest = vertices
                    .iter()
                    .enumerate()
                    .min_by(|a, b| {
                        let da = (a.1.pixel[0] - u).powi(2) + (a.1.pixel[1] - v).powi(2);
                        let db = (b.1.pixel[0] - u).powi(2) + (b.1.pixel[1] - v).powi(2);
                        da.total_cmp(&db)
                    })
                    .map_or(0, |(i, _)| i);
                vertices.rotate_left(nearest);
                has_depth.rotate_left(nearest);
                StartAnchor::Marker { u, v }
            }
            None => StartAnchor::Fallback,
        };
        report.hidden_start = !vertices[0].visible;
        report.hidden_end = false;
        offset_along_rays(&mut vertices, &has_depth, self.config.surface_offset_m);
        if !interpolate_missing(&mut vertices, &has_depth, true) {
            return Ok(Some(Extraction::Unusable(Unusable::NoDepth)));
        }
        smooth_closed(&mut vertices, cfg.smoothing_half_window, &mut self.points_buf);
        let observed = visible_runs(&vertices, false, false, true);
        let Some(resampled) = resample(&vertices, num_points, true) else {
            return Ok(None);
        };
        Ok(Some(Extraction::Usable(finish(ShapeKind::Contour, resampled, observed, *report, start_anchor))))
    }

    /// The raster-first pixel of the padded component holding most object
    /// pixels: the topmost-leftmost pixel that an outer trace starts from.
    fn best_component_start(&mut self) -> Option<usize> {
        let img = &self.padded;
        self.dist.clear();
        self.dist.resize(img.data.len(), -1);
        let mut best: Option<(usize, usize)> = None;
        let mut label = 0i32;
        for seed in 0..img.data.len() {
            if img.data[seed] == 0 || self.dist[seed] >= 0 {
                continue;
            }
            // Raster order: `seed` is this component's topmost-leftmost pixel.
            self.stack.clear();
            self.stack.push(seed);
            self.dist[seed] = label;
            let mut object_count = 0usize;
            while let Some(p) = self.stack.pop() {
                let (x, y) = img.to_image(p);
                object_count += usize::from(self.object.get(x, y));
                for n in img.neighbours(p) {
                    if self.dist[n] < 0 {
                        self.dist[n] = label;
                        self.stack.push(n);
                    }
                }
            }
            label += 1;
            if best.is_none_or(|b| object_count > b.1) {
                best = Some((seed, object_count));
            }
        }
        best.filter(|b| b.1 > 0).map(|b| b.0)
    }

    #[allow(clippy::too_many_arguments)]
    fn surface(
        &mut self,
        frame: &RgbdFrame,
        roi: Roi,
        near: Roi,
        rows: usize,
        cols: usize,
        grasp: Option<Point3<f64>>,
        report: &mut OcclusionReport,
    ) -> Result<Option<Extraction>, CameraError> {
        if let Some(sheet) = self.surface_frame {
            return Ok(Some(self.surface_at_sites(&sheet, frame, roi, near, rows, cols, grasp, report)));
        }
        let cfg = self.config.clone();
        let w = self.object.width;
        let sampler = self.sampler();
        // Extent of the object in each image row.
        let mut extents: Vec<Option<(usize, usize)>> = Vec::with_capacity(roi.y1 - roi.y0 + 1);
        for y in roi.y0..=roi.y1 {
            let row = &self.object.data[y * w + roi.x0..=y * w + roi.x1];
            let first = row.iter().position(|&b| b != 0);
            let last = row.iter().rposition(|&b| b != 0);
            extents.push(first.zip(last).map(|(a, b)| (a + roi.x0, b + roi.x0)));
        }
        // Rows equidistant in 3D along the object's vertical midline.
        let mut mid = Vec::new();
        let mut mid_depth = Vec::new();
        for (k, e) in extents.iter().enumerate() {
            let Some((a, b)) = *e else { continue };
            let (x, y) = ((a + b) / 2, roi.y0 + k);
            let z = sampler.depth_m(frame, &self.object, x, y, &mut self.depth_buf);
            mid.push(Vertex {
                point: z.map_or(Point3::origin(), |z| frame.intrinsics.deproject(x as f64, y as f64, z)),
                pixel: [x as f64, y as f64],
                visible: true,
            });
            mid_depth.push(z.is_some());
        }
        offset_along_rays(&mut mid, &mid_depth, self.config.surface_offset_m);
        if !interpolate_missing(&mut mid, &mid_depth, false) {
            return Ok(Some(Extraction::Unusable(Unusable::NoDepth)));
        }
        let Some(row_samples) = resample(&mid, rows, false) else {
            return Ok(None);
        };
        let top = roi.y0;
        let bottom = roi.y1;
        report.hidden_start = (extents.first().copied().flatten()).is_some_and(|(a, b)| (a..=b).any(|x| self.near_occluder_or_border((x, top))));
        report.hidden_end = (extents.last().copied().flatten()).is_some_and(|(a, b)| (a..=b).any(|x| self.near_occluder_or_border((x, bottom))));

        let mut all = Vec::with_capacity(rows * cols);
        let mut observed = Vec::new();
        for sample in &row_samples {
            // The nearest image row that has object pixels.
            let target = sample.pixel[1].round() as usize;
            let Some(y) = (0..extents.len())
                .filter(|&k| extents[k].is_some())
                .min_by_key(|&k| (roi.y0 + k).abs_diff(target))
                .map(|k| roi.y0 + k)
            else {
                return Ok(None);
            };
            let Some((a, b)) = extents[y - roi.y0] else { return Ok(None) };
            let mut vertices = Vec::with_capacity(b - a + 1);
            let mut has_depth = Vec::with_capacity(b - a + 1);
            for x in a..=b {
                let on_object = self.object.get(x, y) && !self.occluder.get(x, y);
                // The gripper holds the sheet there: its marker hides the grasp itself,
                // not an unknown part of the object. Those pixels count as seen, with
                // depth interpolated along the row from the object's pixels beside them.
                let grasped = self.marker.get_signed(x as i64, y as i64) && !self.occluder.get(x, y);
                let z = if on_object { sampler.depth_m(frame, &self.object, x, y, &mut self.depth_buf) } else { None };
                vertices.push(Vertex {
                    point: z.map_or(Point3::origin(), |z| frame.intrinsics.deproject(x as f64, y as f64, z)),
                    pixel: [x as f64, y as f64],
                    visible: on_object || grasped,
                });
                has_depth.push(z.is_some());
            }
            offset_along_rays(&mut vertices, &has_depth, self.config.surface_offset_m);
            if !interpolate_missing(&mut vertices, &has_depth, false) {
                // A row with no depth: leave it to the prior.
                for v in &mut vertices {
                    v.visible = false;
                }
                let fill = Vertex { point: sample.point, pixel: sample.pixel, visible: false };
                all.extend(std::iter::repeat_n(fill, cols));
                continue;
            }
            smooth_open(&mut vertices, cfg.smoothing_half_window, &mut self.points_buf);
            match resample(&vertices, cols, false) {
                Some(r) => all.extend(r),
                None => {
                    // A one-pixel row: every column at that pixel.
                    all.extend(std::iter::repeat_n(vertices[0], cols));
                }
            }
        }
        // Registration needs the seen area, not only the grid rows: every
        // fourth row, every second pixel.
        for (k, e) in extents.iter().enumerate().step_by(4) {
            let Some((a, b)) = *e else { continue };
            let y = roi.y0 + k;
            let mut vertices = Vec::with_capacity((b - a) / 2 + 1);
            let mut has_depth = Vec::with_capacity((b - a) / 2 + 1);
            for x in (a..=b).step_by(2) {
                let on_object = self.object.get(x, y) && !self.occluder.get(x, y);
                let z = if on_object { sampler.depth_m(frame, &self.object, x, y, &mut self.depth_buf) } else { None };
                vertices.push(Vertex {
                    point: z.map_or(Point3::origin(), |z| frame.intrinsics.deproject(x as f64, y as f64, z)),
                    pixel: [x as f64, y as f64],
                    // Seen pixels without depth are left out.
                    visible: z.is_some(),
                });
                has_depth.push(z.is_some());
            }
            offset_along_rays(&mut vertices, &has_depth, self.config.surface_offset_m);
            let cut_left = self.near_occluder_or_border((a, y));
            let cut_right = self.near_occluder_or_border((b, y));
            observed.extend(visible_runs(&vertices, cut_left, cut_right, false));
        }
        Ok(Some(Extraction::Usable(finish(ShapeKind::Surface, all, observed, *report, StartAnchor::Grid))))
    }
}

impl Extractor {
    /// The surface sampled at the fixed sites of `sheet` ([`Extractor::set_surface_frame`]).
    ///
    /// `grasp`, the gripper point where the gripper holds the sheet
    /// ([`ExtractionConfig::grasp_at_marker`]), is one more point of every site's support,
    /// weighted as the seen points of a disc of the marker's radius around it would be:
    /// the sheet the marker hides passes through it.
    #[allow(clippy::too_many_arguments)]
    fn surface_at_sites(
        &mut self,
        sheet: &SurfaceFrame,
        frame: &RgbdFrame,
        roi: Roi,
        near: Roi,
        rows: usize,
        cols: usize,
        grasp: Option<Point3<f64>>,
        report: &mut OcclusionReport,
    ) -> Extraction {
        let w = self.object.width;
        let (lo, hi) = (self.config.min_depth_m, self.config.max_depth_m);
        // The seen sheet, every second pixel of every second row, in the sheet's frame. The
        // grid is the image's even pixels, not the region's: a region whose corner moves by
        // one pixel with the noise at the silhouette would otherwise sample other pixels.
        let even = |a: usize| a + (a & 1);
        let mut cloud: Vec<Point3<f64>> = Vec::new();
        let mut observed = Vec::new();
        for y in (even(roi.y0)..=roi.y1).step_by(2) {
            let mut run: Vec<Vertex> = Vec::new();
            for x in (even(roi.x0)..=roi.x1).step_by(2) {
                let i = y * w + x;
                let seen = self.object.data[i] != 0 && !self.occluder.get(x, y);
                let z = f64::from(frame.depth_mm[i]) * frame.depth_scale_m;
                if !(seen && z >= lo && z <= hi && frame.depth_mm[i] != 0) {
                    if !run.is_empty() {
                        observed.extend(visible_runs(&run, true, true, false));
                        run.clear();
                    }
                    continue;
                }
                let mut p = frame.intrinsics.deproject(x as f64, y as f64, z);
                if let Some(dir) = p.coords.try_normalize(1e-12) {
                    p += dir * self.config.surface_offset_m;
                }
                cloud.push(sheet.to_local(&p));
                run.push(Vertex { point: p, pixel: [x as f64, y as f64], visible: true });
            }
            if !run.is_empty() {
                observed.extend(visible_runs(&run, true, true, false));
            }
        }
        let sites = sheet.sites(rows, cols);
        let spacing = site_spacing(sheet, rows, cols);
        let radius = 0.75 * spacing;
        let covered = self.covered_by_occluders(sheet, frame, near, &cloud, 0.5 * spacing);
        // The cloud holds one point per 2 × 2 pixels: a disc of the marker's radius at the
        // grasp's depth would have held π r² of them per (2 z / f)².
        let anchor = grasp.map(|g| {
            let footprint = 2.0 * g.z.max(1e-3) / frame.intrinsics.fx;
            let r = self.config.marker_radius_m;
            Anchor { point: sheet.to_local(&g), weight: std::f64::consts::PI * r * r / (footprint * footprint) }
        });
        let mut all = Vec::with_capacity(sites.len());
        let mut self_occluded = Vec::with_capacity(sites.len());
        for site in &sites {
            let fit = local_height(&cloud, anchor.as_ref(), site.x, site.y, radius);
            let point = sheet.to_camera(&Point3::new(site.x, site.y, fit.map_or(0.0, |f| f.height)));
            let pixel = frame.intrinsics.project(&point);
            // A site at the sheet's own edge is seen on fewer sides and its plane is
            // extended to it; with an occluder (or the gripper, which marks as one by its
            // depth) over the site itself, it is hidden. So is a site with an occluder
            // other than the gripper within its plane's support: the occluder cuts the
            // support on one side, and the plane, extended from the other, put sites of a
            // sheet seen at a grazing angle 10–19 mm off the clear view's (on a prediction
            // the next clear view itself, Exp3's CM3).
            let px_per_m = frame.intrinsics.fx / point.z.max(1e-3);
            let clear_of_occluder = pixel.is_some_and(|(u, v)| !self.external_within(u, v, SITE_CLEARANCE * spacing * px_per_m));
            let covered_weight = support_weight(&covered, site.x, site.y, radius);
            let clear_of_occluder = clear_of_occluder && fit.is_some_and(|f| covered_weight <= MAX_COVERED_SHARE * (covered_weight + f.weight));
            let visible = clear_of_occluder
                && fit.is_some_and(|f| f.surrounded || pixel.is_some_and(|(u, v)| !self.occluder_within(u, v, 0.25 * spacing * px_per_m)));
            self_occluded.push(!visible && clear_of_occluder);
            all.push(Vertex { point, pixel: pixel.map_or([f64::NAN; 2], |(u, v)| [u, v]), visible });
        }
        report.hidden_start = all.first().is_some_and(|v| !v.visible);
        report.hidden_end = all.last().is_some_and(|v| !v.visible);
        let mut shape = finish(ShapeKind::Surface, all, observed, *report, StartAnchor::Sites);
        shape.self_occluded = self_occluded;
        Extraction::Usable(shape)
    }
}

impl Extractor {
    /// Where occluders other than the gripper hide the sheet of `sheet`: the points, in the
    /// sheet's frame, where the rays of their pixels (every second pixel of every second
    /// row, as the seen cloud) meet the plane at the seen cloud's median height, within
    /// `margin` of the sheet's extent. The occluder mask is empty outside `near`.
    fn covered_by_occluders(&self, sheet: &SurfaceFrame, frame: &RgbdFrame, near: Roi, cloud: &[Point3<f64>], margin: f64) -> Vec<Point3<f64>> {
        let mut heights: Vec<f64> = cloud.iter().map(|p| p.z).collect();
        if heights.is_empty() {
            return Vec::new();
        }
        let mid = heights.len() / 2;
        let height = *heights.select_nth_unstable_by(mid, f64::total_cmp).1;
        let eye = sheet.to_local(&Point3::origin());
        let b = &sheet.extent;
        let w = self.occluder.width;
        let even = |a: usize| a + (a & 1);
        let mut out = Vec::new();
        for y in (even(near.y0)..=near.y1).step_by(2) {
            for x in (even(near.x0)..=near.x1).step_by(2) {
                if self.occluder.data[y * w + x] == 0 || self.gripper.data[y * w + x] != 0 {
                    continue;
                }
                let ray = sheet.to_local(&frame.intrinsics.deproject(x as f64, y as f64, 1.0)) - eye;
                let t = (height - eye.z) / ray.z;
                if !(t.is_finite() && t > 0.0) {
                    continue;
                }
                let p = eye + ray * t;
                if p.x > b.x_min - margin && p.x < b.x_max + margin && p.y > b.y_min - margin && p.y < b.y_max + margin {
                    out.push(p);
                }
            }
        }
        out
    }
}

/// The pixels of the `rows × cols` sites of `sheet` in its own plane, grown by their
/// planes' support (1.5 site spacings at the nearest site's depth); None when none is in
/// front of the camera.
fn sites_box(sheet: &SurfaceFrame, rows: usize, cols: usize, frame: &RgbdFrame, width: usize, height: usize) -> Option<Roi> {
    let spacing = site_spacing(sheet, rows, cols);
    let (mut lo, mut hi, mut nearest) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2], f64::INFINITY);
    for site in sheet.sites(rows, cols) {
        let p = sheet.to_camera(&site);
        let Some((u, v)) = frame.intrinsics.project(&p) else { continue };
        lo = [lo[0].min(u), lo[1].min(v)];
        hi = [hi[0].max(u), hi[1].max(v)];
        nearest = nearest.min(p.z);
    }
    if !nearest.is_finite() {
        return None;
    }
    let grow = 1.5 * spacing * frame.intrinsics.fx / nearest.max(1e-3);
    let clamp = |v: f64, max: usize| v.clamp(0.0, (max - 1) as f64) as usize;
    Some(Roi { x0: clamp(lo[0] - grow, width), y0: clamp(lo[1] - grow, height), x1: clamp(hi[0] + grow, width), y1: clamp(hi[1] + grow, height) })
}

/// The larger of the spacings of the `rows × cols` sites of `sheet` along its two axes, m.
fn site_spacing(sheet: &SurfaceFrame, rows: usize, cols: usize) -> f64 {
    let b = &sheet.extent;
    ((b.x_max - b.x_min) / cols as f64).max((b.y_max - b.y_min) / rows as f64)
}

/// The weight of a point at squared distance `d2` in a support of squared radius `s2`:
/// (1 − d²/s²)², falling to zero with zero slope at its edge.
fn support_kernel(d2: f64, s2: f64) -> f64 {
    if d2 < s2 { (1.0 - d2 / s2).powi(2) } else { 0.0 }
}

/// The weight [`local_height`] gives `points` around (x, y).
fn support_weight(points: &[Point3<f64>], x: f64, y: f64, radius: f64) -> f64 {
    let s2 = 4.0 * radius * radius;
    points.iter().map(|p| support_kernel((p.x - x).powi(2) + (p.y - y).powi(2), s2)).sum()
}

/// A site whose support an occluder other than the gripper covers by more than this share
/// of its weight is hidden: the plane is fitted to what is left of it. On a sheet seen
/// whole around the site, a straight-edged occluder covers this much only within 0.3 site
/// spacings, which [`SITE_CLEARANCE`] hides already; at the sheet's edge, where the support
/// is cut by half or more, it hides sites the clearance left seen. Without it, in Exp3's
/// CM3 (seeds 1–5), seen sites beside the grasp corner came out up to 13 mm off the clear
/// view's under the occluder, the SPN's predictions from them drifted, and its runs took
/// 60.2 ticks on average against the clear view's 32; with 0.5, 0.3 and 0.15 they took
/// 52.8, 33.4 and 33.2 (filled with the next clear view itself: 53.2 without, then 46.2,
/// 32.6 and 32.6; `shapeservo-experiment paper --object sheet --method cm3 --seed S --fill
/// F`, built with each value).
const MAX_COVERED_SHARE: f64 = 0.3;

/// How far from a site, in site spacings, an occluder other than the gripper hides it. In
/// Exp3's CM3 filled with the next clear view itself (seeds 1–5, with the camera edge's
/// default least seen share of 0.3), 0.25 left visible sites up to 21 mm off the clear
/// view's beside the occluder and the runs took 1.23× the clear view's ticks; 0.5 took
/// 1.13×; 1.0 hid every site while the occluder was over the sheet, and took 2.2×
/// (`dump_servo sheet truth S` and `dump_servo sheet truth S DIR OUT clear`, built with this
/// constant at each value).
const SITE_CLEARANCE: f64 = 0.5;

/// Whether `hit` holds for a pixel of the square window of half-width `radius_px` (at least
/// 1) around pixel (u, v).
fn any_within(u: f64, v: f64, radius_px: f64, hit: impl Fn(i64, i64) -> bool) -> bool {
    let r = radius_px.ceil().max(1.0) as i64;
    let (cu, cv) = (u.round() as i64, v.round() as i64);
    (cv - r..=cv + r).any(|y| (cu - r..=cu + r).any(|x| hit(x, y)))
}

/// A point the sheet is known to pass through, with the weight of `weight` seen points.
#[derive(Debug, Clone, Copy)]
struct Anchor {
    point: Point3<f64>,
    weight: f64,
}

/// A sheet's height at one site.
#[derive(Debug, Clone, Copy)]
struct SiteHeight {
    height: f64,
    /// The seen points' total weight in the fit.
    weight: f64,
    /// Seen points lie around the site on at least three of its four sides: the height is
    /// interpolated, not extended past the seen part.
    surrounded: bool,
}

/// z' at (x, y) of the plane z' = a + b·(x'−x) + c·(y'−y) fitted by weighted least squares
/// to the cloud points within 2·`radius` of (x, y) in the plane, with weights
/// (1 − (d/2r)²)², which fall to zero with zero slope at the edge of the support: a point
/// that enters or leaves it changes the fit continuously. A fit with a hard minimum count
/// inside `radius` flips, at a site the sheet has drawn back from, between a plane through
/// a handful of edge points and one through the wider support (measured: 43 mm apart, from
/// one frame to the next, with the gripper still). A weak ridge on the slopes keeps a
/// support that is a thin strip along the sheet's edge from tilting the plane wildly.
/// `surrounded` counts the points within `radius` only. None with fewer than 6 points.
/// `anchor`, within the support, enters the fit as its weight's worth of points there,
/// and counts for neither.
fn local_height(cloud: &[Point3<f64>], anchor: Option<&Anchor>, x: f64, y: f64, radius: f64) -> Option<SiteHeight> {
    let support = 2.0 * radius;
    let s2 = support * support;
    let r2 = radius * radius;
    let mut quadrants = [0usize; 4];
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    let mut count = 0usize;
    for p in cloud {
        let (dx, dy) = (p.x - x, p.y - y);
        let d2 = dx * dx + dy * dy;
        if d2 >= s2 {
            continue;
        }
        let wgt = support_kernel(d2, s2);
        let a = nalgebra::Vector3::new(1.0, dx, dy);
        ata += a * a.transpose() * wgt;
        atb += a * (p.z * wgt);
        if d2 < r2 {
            quadrants[usize::from(dx >= 0.0) + 2 * usize::from(dy >= 0.0)] += 1;
        }
        count += 1;
    }
    const MIN_PER_SIDE: usize = 3;
    if count < 6 {
        return None;
    }
    let weight = ata[(0, 0)];
    if let Some(anchor) = anchor {
        let (dx, dy) = (anchor.point.x - x, anchor.point.y - y);
        let d2 = dx * dx + dy * dy;
        if d2 < s2 {
            let wgt = anchor.weight * support_kernel(d2, s2);
            let a = nalgebra::Vector3::new(1.0, dx, dy);
            ata += a * a.transpose() * wgt;
            atb += a * (anchor.point.z * wgt);
        }
    }
    // Ridge λ = W·(0.05·support)², W the total weight: next to a spread of points of the
    // support's size it is negligible; across a strip it holds the slope near zero.
    let ridge = ata[(0, 0)] * (0.05 * support).powi(2);
    ata[(1, 1)] += ridge;
    ata[(2, 2)] += ridge;
    let surrounded = quadrants.iter().filter(|&&q| q >= MIN_PER_SIDE).count() >= 3;
    let solution = ata.cholesky()?.solve(&atb);
    solution[0].is_finite().then_some(SiteHeight { height: solution[0], weight, surrounded })
}

/// For each index, the smaller of the nearest set values (not `u16::MAX`)
/// to its left and right within `radius`, else `u16::MAX`.
fn nearest_within(src: &[u16], out: &mut [u16], radius: usize) {
    let n = src.len();
    let mut last: Option<usize> = None;
    for i in 0..n {
        if src[i] != u16::MAX {
            last = Some(i);
        }
        out[i] = match last {
            Some(j) if i - j <= radius => src[j],
            _ => u16::MAX,
        };
    }
    let mut next: Option<usize> = None;
    for i in (0..n).rev() {
        if src[i] != u16::MAX {
            next = Some(i);
        }
        if let Some(j) = next
            && j - i <= radius
        {
            out[i] = out[i].min(src[j]);
        }
    }
}

/// Moves deprojected points along their viewing rays by `offset_m`.
fn offset_along_rays(vertices: &mut [Vertex], has_depth: &[bool], offset_m: f64) {
    if offset_m == 0.0 {
        return;
    }
    for (v, &d) in vertices.iter_mut().zip(has_depth) {
        if d && let Some(dir) = v.point.coords.try_normalize(1e-12) {
            v.point += dir * offset_m;
        }
    }
}

/// Runs of seen vertices as 3D polylines; a break between two runs is a cut
/// on both sides, the sequence's own ends are cut as given. On a closed
/// sequence the runs wrap around.
fn visible_runs(vertices: &[Vertex], start_cut: bool, end_cut: bool, closed: bool) -> Vec<ObservedRun> {
    let mut runs: Vec<ObservedRun> = Vec::new();
    let mut current: Option<ObservedRun> = None;
    for (i, v) in vertices.iter().enumerate() {
        if v.visible {
            current
                .get_or_insert_with(|| ObservedRun { points: Vec::new(), cut_at_start: i > 0 || start_cut, cut_at_end: false })
                .points
                .push(v.point);
        } else if let Some(mut run) = current.take() {
            run.cut_at_end = true;
            runs.push(run);
        }
    }
    if let Some(mut run) = current.take() {
        run.cut_at_end = end_cut;
        runs.push(run);
    }
    if closed && runs.len() > 1 {
        let wraps = vertices.first().is_some_and(|v| v.visible) && vertices.last().is_some_and(|v| v.visible);
        if wraps {
            let first = runs.remove(0);
            if let Some(last) = runs.last_mut() {
                last.points.extend(first.points);
                last.cut_at_end = first.cut_at_end;
            }
        }
    }
    runs
}

fn finish(kind: ShapeKind, resampled: Vec<Vertex>, observed: Vec<ObservedRun>, occlusion: OcclusionReport, start: StartAnchor) -> ExtractedShape {
    ExtractedShape {
        kind,
        points: resampled.iter().map(|v| v.point).collect(),
        visible: resampled.iter().map(|v| v.visible).collect(),
        pixels: resampled.iter().map(|v| v.pixel).collect(),
        observed,
        occlusion,
        start,
        self_occluded: vec![false; resampled.len()],
    }
}

/// Few object pixels: hidden when an occluder is in view, else absent.
fn absent_or_hidden(object_px: usize, occluder_px: usize) -> Unusable {
    if occluder_px > 0 {
        Unusable::Hidden { object_px, occluder_px }
    } else {
        Unusable::Absent { object_px }
    }
}

fn count_in(mask: &Mask, roi: Roi) -> usize {
    (roi.y0..=roi.y1)
        .map(|y| mask.data[y * mask.width + roi.x0..=y * mask.width + roi.x1].iter().filter(|&&b| b != 0).count())
        .sum()
}

fn count_both(a: &Mask, b: &Mask, roi: Roi) -> usize {
    let mut n = 0;
    for y in roi.y0..=roi.y1 {
        for x in roi.x0..=roi.x1 {
            let i = y * a.width + x;
            n += usize::from(a.data[i] != 0 && b.data[i] != 0);
        }
    }
    n
}

/// Clears the occluder pixels outside `keep`; `set` bounds where any are.
fn clear_outside(mask: &mut Mask, set: Option<Roi>, keep: Roi) {
    let Some(set) = set else { return };
    let w = mask.width;
    for y in set.y0..=set.y1 {
        let row = &mut mask.data[y * w..(y + 1) * w];
        if y < keep.y0 || y > keep.y1 {
            row[set.x0..=set.x1].fill(0);
        } else {
            if set.x0 < keep.x0 {
                row[set.x0..keep.x0].fill(0);
            }
            if set.x1 > keep.x1 {
                row[keep.x1 + 1..=set.x1].fill(0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points of the curved sheet z' = 4·x'² on an arc at `distance` from the origin, at
    /// the angles (degrees) given, on the side the sheet has drawn back to (x' < 0).
    fn arc(distance: f64, angles_deg: impl IntoIterator<Item = f64>) -> Vec<Point3<f64>> {
        angles_deg
            .into_iter()
            .map(|a| {
                let (x, y) = (distance * a.to_radians().cos(), distance * a.to_radians().sin());
                Point3::new(x, y, 4.0 * x * x)
            })
            .collect()
    }

    /// At a site the sheet has drawn back from, the seen points lie on one side, and how
    /// many of them fall inside the radius changes with the noise from frame to frame. One
    /// more point entering the support must move the site's height only a little.
    #[test]
    fn a_site_height_moves_little_when_one_point_enters_its_support() {
        let radius = 0.05;
        // The wider support: arcs between 1.2 and 1.9 radii, over the half-plane x' < 0.
        let mut cloud: Vec<Point3<f64>> = (0..8)
            .flat_map(|k| arc(radius * (1.2 + 0.1 * f64::from(k)), (0..19).map(|i| 100.0 + 8.75 * f64::from(i))))
            .collect();
        // Five seen points just inside the radius.
        cloud.extend(arc(0.97 * radius, [160.0, 170.0, 180.0, 190.0, 200.0]));
        let before = local_height(&cloud, None, 0.0, 0.0, radius).expect("a height from the wider support").height;
        // A sixth.
        cloud.extend(arc(0.97 * radius, [150.0]));
        let after = local_height(&cloud, None, 0.0, 0.0, radius).expect("a height with one more point").height;
        let moved = (after - before).abs();
        println!("height {before:.5} m -> {after:.5} m: moved {:.3} mm", moved * 1e3);
        assert!(moved < 2e-4, "one more point moved the site's height by {:.2} mm", moved * 1e3);
    }

    /// The gripper's silhouette cuts a site's support by more or less from frame to frame
    /// as the arm moves. On a curved sheet the plane extended over the cut then moves with
    /// the cut, not with the sheet; the grasp, a point the sheet passes through on the cut
    /// side, holds it. The anchor weighs what the seen points of a 1.5 cm disc would.
    #[test]
    fn the_grasp_holds_a_site_whose_support_the_gripper_cuts() {
        let radius = 0.05;
        // The sheet z' = 4·x'², seen every 2 mm within the support, up to the cut at x'.
        let seen = |cut: f64| -> Vec<Point3<f64>> {
            (-50..=50)
                .flat_map(|i| (-50..=50).map(move |j| (0.002 * f64::from(i), 0.002 * f64::from(j))))
                .filter(|&(x, y)| x < cut && x * x + y * y < 4.0 * radius * radius)
                .map(|(x, y)| Point3::new(x, y, 4.0 * x * x))
                .collect()
        };
        let grasp = Anchor { point: Point3::new(0.06, 0.0, 4.0 * 0.06 * 0.06), weight: std::f64::consts::PI * 0.015 * 0.015 / (0.002 * 0.002) };
        let height = |cut: f64, anchor: Option<&Anchor>| local_height(&seen(cut), anchor, 0.0, 0.0, radius).expect("a height").height;
        // The cut moving from 3 to 1 cm beyond the site.
        let free = (height(0.03, None) - height(0.01, None)).abs();
        let held = (height(0.03, Some(&grasp)) - height(0.01, Some(&grasp))).abs();
        println!("the cut moving 2 cm moved the height {:.2} mm extended, {:.2} mm through the grasp", free * 1e3, held * 1e3);
        assert!(free > 1e-3, "the extended plane was meant to move with the cut, not {:.2} mm", free * 1e3);
        assert!(held < 0.5 * free, "through the grasp it moved {:.2} mm, extended {:.2} mm", held * 1e3, free * 1e3);
        // Outside the support it changes nothing.
        let far = Anchor { point: Point3::new(0.2, 0.0, 0.0), ..grasp };
        assert_eq!(height(0.01, Some(&far)), height(0.01, None));
    }
}
