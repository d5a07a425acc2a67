//! The virtual RGB-D camera: D455-like pinhole intrinsics, a fixed eye-to-hand
//! pose (Fig. 27), a z-buffer renderer for RGB, 16-bit depth (mm, like Z16)
//! with stereo-like noise and edge holes, and per-frame ground truth.

use nalgebra::{Isometry3, Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::SimError;
use crate::objects::{Geometry, build};
use crate::occluder::OccluderState;
use crate::rng::{SplitMix, mix64};
use crate::scenario::{CameraParams, DepthNoise, Intrinsics, ObjectKind, Scenario, SceneParams};
use crate::world::{World, WorldSnapshot};

/// Object colour, RGB8 (HSV ≈ 224°, 0.83, 0.90). Shading scales it by 0.55–1.0,
/// so hue and saturation stay put: threshold H ∈ [210°, 240°], S > 0.6, V > 0.4.
pub const OBJECT_RGB: [u8; 3] = [40, 90, 230];
/// Gripper marker sphere, RGB8 (HSV ≈ 128°, 0.80, 0.78).
pub const MARKER_RGB: [u8; 3] = [40, 200, 60];
/// Gripper body (wrist above the marker), RGB8, dark grey.
pub const GRIPPER_RGB: [u8; 3] = [70, 70, 75];
/// Cardboard occluder, RGB8 (HSV ≈ 30°, 0.56, 0.63).
pub const OCCLUDER_RGB: [u8; 3] = [160, 115, 70];
/// Table, two greys in a 5 cm checker.
pub const TABLE_RGB: [[u8; 3]; 2] = [[150, 150, 150], [165, 165, 165]];
/// Back wall, RGB8 (low saturation beige).
pub const WALL_RGB: [u8; 3] = [215, 205, 185];
/// Pixels whose ray hits nothing, RGB8.
pub const VOID_RGB: [u8; 3] = [30, 30, 30];

/// Per-pixel labels of [`RenderedFrame::labels`].
pub mod label {
    /// Table, wall or nothing.
    pub const BACKGROUND: u8 = 0;
    /// The manipulated object.
    pub const OBJECT: u8 = 1;
    /// Gripper body or marker.
    pub const GRIPPER: u8 = 2;
    /// The cardboard occluder.
    pub const OCCLUDER: u8 = 3;
}

/// Nothing nearer than this to the optical centre is drawn, m.
const NEAR_M: f64 = 0.02;
/// A ground-truth point counts as visible when the surface seen at its pixel is
/// no nearer than (tube radius + this), m.
const VISIBILITY_TOLERANCE_M: f64 = 0.005;
/// Gripper body drawn above the marker: length and radius, m.
const GRIPPER_BODY_LENGTH_M: f64 = 0.18;
const GRIPPER_BODY_RADIUS_M: f64 = 0.009;

/// Camera pose: the camera-from-world isometry (OpenCV axes: x right, y down, z forward).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Extrinsics {
    /// Maps world points into the camera frame: `p_c = camera_from_world · p_w`.
    pub camera_from_world: Isometry3<f64>,
}

impl Extrinsics {
    /// Camera at `eye` looking at `target`, image up along world +z.
    pub fn look_at(eye: Point3<f64>, target: Point3<f64>) -> Result<Extrinsics, SimError> {
        let forward = (target - eye)
            .try_normalize(1e-9)
            .ok_or_else(|| SimError::InvalidInput("camera target equals its position".into()))?;
        let right = forward
            .cross(&Vector3::z())
            .try_normalize(1e-6)
            .ok_or_else(|| SimError::InvalidInput("camera optical axis is vertical".into()))?;
        let down = forward.cross(&right);
        // Rows of camera_from_world's rotation are the camera axes in world coordinates.
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
            right.transpose(),
            down.transpose(),
            forward.transpose(),
        ]));
        let rotation = UnitQuaternion::from_rotation_matrix(&rot);
        let translation = Translation3::from(-(rotation * eye.coords));
        Ok(Extrinsics { camera_from_world: Isometry3::from_parts(translation, rotation) })
    }

    /// From the scenario's camera block.
    pub fn from_camera_params(params: &CameraParams) -> Result<Extrinsics, SimError> {
        Extrinsics::look_at(Point3::from(params.position_m), Point3::from(params.look_at_m))
    }

    /// Optical centre in the world frame.
    pub fn optical_center_world(&self) -> Point3<f64> {
        self.camera_from_world.inverse() * Point3::origin()
    }
}

impl Intrinsics {
    /// Pixel of a camera-frame point, `None` behind the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<Point2<f64>> {
        (p.z > 0.0).then(|| Point2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Camera-frame point at pixel `(u, v)` with depth (z) `z_m`.
    pub fn deproject(&self, u: f64, v: f64, z_m: f64) -> Point3<f64> {
        Point3::new((u - self.cx) * z_m / self.fx, (v - self.cy) * z_m / self.fy, z_m)
    }

    /// Row-major index of the pixel nearest to `p`, if inside the image.
    pub fn pixel_index(&self, p: &Point2<f64>) -> Option<usize> {
        let u = p.x.round();
        let v = p.y.round();
        if u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64 {
            Some(v as usize * self.width as usize + u as usize)
        } else {
            None
        }
    }
}

impl DepthNoise {
    /// Standard deviation of the depth error at depth `z_m`, m.
    pub fn sigma_m(&self, z_m: f64, fx: f64) -> f64 {
        self.floor_m + z_m * z_m * self.subpixel_rms_px / (fx * self.baseline_m)
    }
}

/// One rendered frame and its ground truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RenderedFrame {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Intrinsics the frame was rendered with.
    pub intrinsics: Intrinsics,
    /// RGB8, row-major, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// Depth z in millimetres, row-major; 0 = no valid depth (RealSense Z16 convention).
    pub depth_mm: Vec<u16>,
    /// What each pixel shows (see [`label`]).
    pub labels: Vec<u8>,
    /// Ground truth: N ordered object points, camera frame, m.
    pub gt_points_camera: Vec<Point3<f64>>,
    /// Their (sub-pixel) projections.
    pub gt_pixels: Vec<Point2<f64>>,
    /// Whether each point is seen: inside the image, and the surface at its
    /// pixel is the object itself (not the occluder, the gripper or another
    /// part of the object in front of it).
    pub gt_visible: Vec<bool>,
    /// World tick of the frame.
    pub tick: u64,
    /// World time of the frame, s.
    pub time_s: f64,
}

struct Buffers {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
    depth: Vec<f32>,
    labels: Vec<u8>,
}

/// A fixed RGB-D camera for one scenario. Rendering is a pure function of the
/// scenario and the [`WorldSnapshot`], so a snapshot sent over the network
/// renders to identical bytes on the other side.
#[derive(Clone, Debug)]
pub struct Camera {
    intrinsics: Intrinsics,
    extrinsics: Extrinsics,
    noise: DepthNoise,
    seed: u64,
    kind: ObjectKind,
    geometry: Geometry,
    sample_points: usize,
    marker_radius_m: f64,
    background_rgb: Vec<u8>,
    background_depth: Vec<f32>,
    /// 2¹⁶ standard-normal samples; each pixel's noise picks one with 16 bits
    /// of a per-frame hash, so one hash serves four pixels.
    normal_table: Vec<f32>,
}

impl Camera {
    /// The scenario's camera (the static background is rendered once here).
    pub fn new(scenario: &Scenario) -> Result<Camera, SimError> {
        scenario.validate()?;
        let intrinsics = scenario.camera.intrinsics;
        let extrinsics = Extrinsics::from_camera_params(&scenario.camera)?;
        let geometry = build(scenario).geometry;
        let (background_rgb, background_depth) = render_background(&intrinsics, &extrinsics, &scenario.scene);
        Ok(Camera {
            intrinsics,
            extrinsics,
            noise: scenario.camera.noise,
            seed: scenario.seed,
            kind: scenario.kind(),
            geometry,
            sample_points: scenario.sample_points,
            marker_radius_m: scenario.gripper.marker_radius_m,
            background_rgb,
            background_depth,
            normal_table: {
                let mut rng = SplitMix::new(0x0D45_5D45_5D45_5D45);
                (0..1usize << 16).map(|_| rng.normal() as f32).collect()
            },
        })
    }

    /// Intrinsics.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// Extrinsics.
    pub fn extrinsics(&self) -> &Extrinsics {
        &self.extrinsics
    }

    /// Depth noise model.
    pub fn noise(&self) -> &DepthNoise {
        &self.noise
    }

    /// Renders `world` with the given occluder state (pass
    /// `world.occluder_state()` for the scheduled one, or [`OccluderState::absent`]).
    pub fn render(&self, world: &World, occluder: &OccluderState) -> Result<RenderedFrame, SimError> {
        let mut snapshot = world.snapshot();
        snapshot.occluder = occluder.clone();
        self.render_snapshot(&snapshot)
    }

    /// Renders a snapshot (e.g. received from the robot node).
    pub fn render_snapshot(&self, snapshot: &WorldSnapshot) -> Result<RenderedFrame, SimError> {
        self.check_snapshot(snapshot)?;
        let width = self.intrinsics.width as usize;
        let height = self.intrinsics.height as usize;
        let mut buf = Buffers {
            width,
            height,
            rgb: self.background_rgb.clone(),
            depth: self.background_depth.clone(),
            labels: vec![label::BACKGROUND; width * height],
        };
        let iso = self.extrinsics.camera_from_world;
        let nodes_cam: Vec<Point3<f64>> = snapshot.nodes_m.iter().map(|p| iso * p).collect();
        match self.geometry {
            Geometry::Tube { nodes, radius_m, closed, .. } => {
                let segments = if closed { nodes } else { nodes - 1 };
                for k in 0..segments {
                    let a = nodes_cam[k];
                    let b = nodes_cam[(k + 1) % nodes];
                    self.draw_capsule(&mut buf, &a, &b, radius_m, OBJECT_RGB, label::OBJECT);
                }
            }
            Geometry::Grid { rows, cols } => {
                for i in 0..rows - 1 {
                    for j in 0..cols - 1 {
                        let p = |r: usize, c: usize| nodes_cam[r * cols + c];
                        self.draw_triangle(&mut buf, [p(i, j), p(i + 1, j), p(i + 1, j + 1)], OBJECT_RGB, label::OBJECT);
                        self.draw_triangle(&mut buf, [p(i, j), p(i + 1, j + 1), p(i, j + 1)], OBJECT_RGB, label::OBJECT);
                    }
                }
            }
        }
        let r = snapshot.gripper_m;
        let wrist_bottom = iso * (r + Vector3::z() * (self.marker_radius_m + GRIPPER_BODY_RADIUS_M));
        let wrist_top = iso * (r + Vector3::z() * GRIPPER_BODY_LENGTH_M);
        self.draw_capsule(&mut buf, &wrist_bottom, &wrist_top, GRIPPER_BODY_RADIUS_M, GRIPPER_RGB, label::GRIPPER);
        let marker = iso * r;
        self.draw_sphere(&mut buf, &marker, self.marker_radius_m, MARKER_RGB, label::GRIPPER);
        if snapshot.occluder.present {
            let c = snapshot.occluder.corners().map(|p| iso * p);
            self.draw_triangle(&mut buf, [c[0], c[1], c[2]], OCCLUDER_RGB, label::OCCLUDER);
            self.draw_triangle(&mut buf, [c[0], c[2], c[3]], OCCLUDER_RGB, label::OCCLUDER);
        }

        let depth_mm = self.depth_image(&buf.depth, snapshot.tick);

        let points_world = self.geometry.sample(&snapshot.nodes_m, self.sample_points)?;
        let tube_radius = match self.geometry {
            Geometry::Tube { radius_m, .. } => radius_m,
            Geometry::Grid { .. } => 0.0,
        };
        let mut gt_points_camera = Vec::with_capacity(points_world.len());
        let mut gt_pixels = Vec::with_capacity(points_world.len());
        let mut gt_visible = Vec::with_capacity(points_world.len());
        for p in &points_world {
            let pc = iso * p;
            let pixel = self.intrinsics.project(&pc).unwrap_or(Point2::new(f64::NAN, f64::NAN));
            let seen_at = |idx: usize| {
                buf.labels[idx] == label::OBJECT
                    && f64::from(buf.depth[idx]) >= pc.z - tube_radius - VISIBILITY_TOLERANCE_M
            };
            let visible = self.intrinsics.pixel_index(&pixel).is_some_and(|idx| {
                // Points on the rim of a mesh project onto its silhouette, where
                // the nearest pixel centre may fall just outside: there a
                // neighbouring pixel counts too.
                seen_at(idx) || (on_rim(&self.geometry, gt_points_camera.len(), self.sample_points) && {
                    let (u, v) = (idx % width, idx / width);
                    (v.saturating_sub(1)..=(v + 1).min(height - 1))
                        .any(|vv| (u.saturating_sub(1)..=(u + 1).min(width - 1)).any(|uu| seen_at(vv * width + uu)))
                })
            });
            gt_points_camera.push(pc);
            gt_pixels.push(pixel);
            gt_visible.push(visible);
        }
        Ok(RenderedFrame {
            width: self.intrinsics.width,
            height: self.intrinsics.height,
            intrinsics: self.intrinsics,
            rgb: buf.rgb,
            depth_mm,
            labels: buf.labels,
            gt_points_camera,
            gt_pixels,
            gt_visible,
            tick: snapshot.tick,
            time_s: snapshot.time_s,
        })
    }

    fn check_snapshot(&self, s: &WorldSnapshot) -> Result<(), SimError> {
        if s.kind != self.kind {
            return Err(SimError::SnapshotMismatch(format!(
                "snapshot holds a {}, the camera's scenario a {}",
                s.kind.name(),
                self.kind.name()
            )));
        }
        if s.nodes_m.len() != self.geometry.node_count() {
            return Err(SimError::SnapshotMismatch(format!(
                "{} nodes, expected {}",
                s.nodes_m.len(),
                self.geometry.node_count()
            )));
        }
        let finite = |p: &Point3<f64>| p.iter().all(|v| v.is_finite());
        if !s.nodes_m.iter().all(finite) || !finite(&s.gripper_m) || !finite(&s.occluder.center_m) {
            return Err(SimError::SnapshotMismatch("non-finite position".into()));
        }
        Ok(())
    }

    /// Z16-like depth from the noise-free z-buffer: noise σ(z), range limits,
    /// and holes on the far side of depth jumps.
    fn depth_image(&self, z: &[f32], tick: u64) -> Vec<u16> {
        let width = self.intrinsics.width as usize;
        let height = self.intrinsics.height as usize;
        let n = &self.noise;
        let fx = self.intrinsics.fx;
        let quad = (n.subpixel_rms_px / (fx * n.baseline_m)) as f32;
        let floor = n.floor_m as f32;
        let (zmin, zmax) = (n.min_range_m as f32, n.max_range_m as f32);
        let frame_key = mix64(self.seed ^ mix64(tick.wrapping_mul(0xA24B_AED4_963E_E407)));
        let table = &self.normal_table;
        let mut out = vec![0u16; z.len()];
        for (chunk, (zs, os)) in z.chunks(4).zip(out.chunks_mut(4)).enumerate() {
            let h = mix64(frame_key.wrapping_add(chunk as u64));
            for (k, (&zi, o)) in zs.iter().zip(os.iter_mut()).enumerate() {
                if !(zi >= zmin && zi <= zmax) {
                    continue;
                }
                let sigma = floor + quad * zi * zi;
                let normal = table[((h >> (16 * k)) & 0xFFFF) as usize];
                let mm = (zi + sigma * normal) * 1000.0;
                // mm ≥ 1 after the clamp, so adding ½ and truncating rounds.
                *o = (mm.clamp(1.0, 65535.0) + 0.5) as u16;
            }
        }
        let thr = n.edge_threshold_m as f32;
        // A jump between 4-neighbours (or finite next to infinite) removes the
        // far pixel. Row slices keep the loops free of index arithmetic.
        let jump = |a: f32, b: f32| (a - b).abs() > thr || a.is_finite() != b.is_finite();
        for v in 0..height {
            let row = &z[v * width..(v + 1) * width];
            for u in 0..width - 1 {
                let (a, b) = (row[u], row[u + 1]);
                if jump(a, b) {
                    out[v * width + if a > b { u } else { u + 1 }] = 0;
                }
            }
            if v + 1 < height {
                let below = &z[(v + 1) * width..(v + 2) * width];
                for u in 0..width {
                    let (a, b) = (row[u], below[u]);
                    if jump(a, b) {
                        out[if a > b { v * width + u } else { (v + 1) * width + u }] = 0;
                    }
                }
            }
        }
        out
    }

    /// Screen-space capsule: per pixel, the distance to
    /// the projected axis gives a round cross-section bulging towards the camera.
    fn draw_capsule(&self, buf: &mut Buffers, a: &Point3<f64>, b: &Point3<f64>, radius_m: f64, rgb: [u8; 3], lab: u8) {
        if a.z <= NEAR_M || b.z <= NEAR_M {
            return;
        }
        let k = &self.intrinsics;
        let (Some(pa), Some(pb)) = (k.project(a), k.project(b)) else { return };
        let ra = k.fx * radius_m / a.z;
        let rb = k.fx * radius_m / b.z;
        let rmax = ra.max(rb);
        let Some((u0, u1, v0, v1)) = clip_box(
            pa.x.min(pb.x) - rmax,
            pa.x.max(pb.x) + rmax,
            pa.y.min(pb.y) - rmax,
            pa.y.max(pb.y) + rmax,
            buf.width,
            buf.height,
        ) else {
            return;
        };
        let ab = pb - pa;
        let len2 = ab.norm_squared();
        for v in v0..=v1 {
            for u in u0..=u1 {
                let p = Point2::new(u as f64, v as f64);
                let t = if len2 > 1e-12 { ((p - pa).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
                let c = pa + ab * t;
                let d2 = (p - c).norm_squared();
                let r = ra + (rb - ra) * t;
                if d2 >= r * r {
                    continue;
                }
                let bulge = (1.0 - d2 / (r * r)).sqrt();
                let z = a.z + (b.z - a.z) * t - radius_m * bulge;
                let i = v * buf.width + u;
                if (z as f32) < buf.depth[i] {
                    buf.depth[i] = z as f32;
                    buf.labels[i] = lab;
                    put_rgb(&mut buf.rgb, i, rgb, 0.55 + 0.45 * bulge);
                }
            }
        }
    }

    /// Sphere, ray-traced: each pixel's ray is intersected with it, so the depth is where
    /// that ray meets the surface, as a depth camera measures it.
    fn draw_sphere(&self, buf: &mut Buffers, centre: &Point3<f64>, radius_m: f64, rgb: [u8; 3], lab: u8) {
        if centre.z - radius_m <= NEAR_M {
            return;
        }
        let k = &self.intrinsics;
        let Some(pc) = k.project(centre) else { return };
        // The silhouette's half-angle is asin(r/|c|); bound it generously on screen.
        let reach = 1.5 * k.fx.max(k.fy) * radius_m / (centre.z - radius_m) + 2.0;
        let Some((u0, u1, v0, v1)) = clip_box(pc.x - reach, pc.x + reach, pc.y - reach, pc.y + reach, buf.width, buf.height) else {
            return;
        };
        let c = centre.coords;
        let c2_r2 = c.norm_squared() - radius_m * radius_m;
        for v in v0..=v1 {
            for u in u0..=u1 {
                // Ray x = t·d with d.z = 1, so t is the depth.
                let d = Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                let (dd, dc) = (d.norm_squared(), d.dot(&c));
                let disc = dc * dc - dd * c2_r2;
                if disc <= 0.0 {
                    continue;
                }
                let z = (dc - disc.sqrt()) / dd;
                let i = v * buf.width + u;
                if (z as f32) < buf.depth[i] {
                    let normal = (d * z - c) / radius_m;
                    let facing = (-normal.dot(&d) / dd.sqrt()).clamp(0.0, 1.0);
                    buf.depth[i] = z as f32;
                    buf.labels[i] = lab;
                    put_rgb(&mut buf.rgb, i, rgb, 0.55 + 0.45 * facing);
                }
            }
        }
    }

    /// Flat-shaded triangle with perspective-correct depth (1/z is affine on screen).
    fn draw_triangle(&self, buf: &mut Buffers, tri: [Point3<f64>; 3], rgb: [u8; 3], lab: u8) {
        if tri.iter().any(|p| p.z <= NEAR_M) {
            return;
        }
        let k = &self.intrinsics;
        let (Some(p0), Some(p1), Some(p2)) = (k.project(&tri[0]), k.project(&tri[1]), k.project(&tri[2])) else {
            return;
        };
        let area = edge(&p0, &p1, &p2);
        if area.abs() < 1e-9 {
            return;
        }
        let Some((u0, u1, v0, v1)) = clip_box(
            p0.x.min(p1.x).min(p2.x),
            p0.x.max(p1.x).max(p2.x),
            p0.y.min(p1.y).min(p2.y),
            p0.y.max(p1.y).max(p2.y),
            buf.width,
            buf.height,
        ) else {
            return;
        };
        let normal = (tri[1] - tri[0]).cross(&(tri[2] - tri[0]));
        let centroid = (tri[0].coords + tri[1].coords + tri[2].coords) / 3.0;
        let facing = normal
            .try_normalize(1e-18)
            .zip(centroid.try_normalize(1e-18))
            .map_or(1.0, |(n, c)| n.dot(&c).abs());
        let shade = 0.45 + 0.55 * facing;
        let w = [1.0 / tri[0].z, 1.0 / tri[1].z, 1.0 / tri[2].z];
        let inv_area = 1.0 / area;
        let eps = -1e-9;
        for v in v0..=v1 {
            for u in u0..=u1 {
                let p = Point2::new(u as f64, v as f64);
                let l0 = edge(&p1, &p2, &p) * inv_area;
                let l1 = edge(&p2, &p0, &p) * inv_area;
                let l2 = 1.0 - l0 - l1;
                if l0 < eps || l1 < eps || l2 < eps {
                    continue;
                }
                let z = 1.0 / (l0 * w[0] + l1 * w[1] + l2 * w[2]);
                let i = v * buf.width + u;
                if (z as f32) < buf.depth[i] {
                    buf.depth[i] = z as f32;
                    buf.labels[i] = lab;
                    put_rgb(&mut buf.rgb, i, rgb, shade);
                }
            }
        }
    }
}

/// Whether sample `i` of `n` lies on the boundary of a grid lattice.
fn on_rim(geometry: &Geometry, i: usize, n: usize) -> bool {
    match geometry {
        Geometry::Tube { .. } => false,
        Geometry::Grid { .. } => {
            let (a, b) = crate::objects::lattice_shape(n);
            let (row, col) = (i / b, i % b);
            row == 0 || row + 1 == a || col == 0 || col + 1 == b
        }
    }
}

#[inline]
fn edge(a: &Point2<f64>, b: &Point2<f64>, p: &Point2<f64>) -> f64 {
    (b.x - a.x) * (p.y - a.y) - (b.y - a.y) * (p.x - a.x)
}

#[inline]
fn put_rgb(rgb: &mut [u8], pixel: usize, colour: [u8; 3], shade: f64) {
    for c in 0..3 {
        rgb[3 * pixel + c] = (f64::from(colour[c]) * shade).round().clamp(0.0, 255.0) as u8;
    }
}

/// Pixel box covering `[umin, umax] × [vmin, vmax]`, clipped to the image.
fn clip_box(umin: f64, umax: f64, vmin: f64, vmax: f64, width: usize, height: usize) -> Option<(usize, usize, usize, usize)> {
    if !(umin.is_finite() && umax.is_finite() && vmin.is_finite() && vmax.is_finite()) {
        return None;
    }
    let u0 = umin.floor().max(0.0);
    let v0 = vmin.floor().max(0.0);
    let u1 = umax.ceil().min(width as f64 - 1.0);
    let v1 = vmax.ceil().min(height as f64 - 1.0);
    (u0 <= u1 && v0 <= v1).then_some((u0 as usize, u1 as usize, v0 as usize, v1 as usize))
}

/// Table plane and back wall, intersected per pixel once per camera.
fn render_background(k: &Intrinsics, e: &Extrinsics, scene: &SceneParams) -> (Vec<u8>, Vec<f32>) {
    let width = k.width as usize;
    let height = k.height as usize;
    let world_from_camera = e.camera_from_world.inverse();
    let eye = world_from_camera * Point3::origin();
    let mut rgb = vec![0u8; 3 * width * height];
    let mut depth = vec![f32::INFINITY; width * height];
    for v in 0..height {
        for u in 0..width {
            // Ray with unit camera z, so the ray parameter is the depth z itself.
            let dir = world_from_camera.rotation
                * Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
            let mut best = f64::INFINITY;
            let mut colour = VOID_RGB;
            if dir.z < 0.0 {
                let t = (scene.table_height_m - eye.z) / dir.z;
                if t > 0.0 && t < best {
                    best = t;
                    let hit = eye + dir * t;
                    let checker = ((hit.x / 0.05).floor() as i64 + (hit.y / 0.05).floor() as i64).rem_euclid(2);
                    colour = TABLE_RGB[checker as usize];
                }
            }
            if dir.y > 0.0 {
                let t = (scene.wall_y_m - eye.y) / dir.y;
                if t > 0.0 && t < best {
                    best = t;
                    colour = WALL_RGB;
                }
            }
            let i = v * width + u;
            depth[i] = best as f32;
            rgb[3 * i..3 * i + 3].copy_from_slice(&colour);
        }
    }
    (rgb, depth)
}
