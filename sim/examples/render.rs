//! Renders one RGB and one depth frame per object, with and without the
//! occluder, as PNGs:
//!
//!     cargo run --release -p shapeservo-sim --example render -- --out DIR
//!
//! Files: `{cable,loop,sheet,plate}_{clear,occluded}_{rgb,depth}.png`. Depth
//! PNGs are 16-bit grey in millimetres (the Z16 values as they are), plus an
//! 8-bit `_depthvis.png` scaled for viewing (near = bright, holes = black).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use nalgebra::{Point3, Vector3};
use shapeservo_sim::{Camera, ObjectKind, OccluderState, Scenario, World};

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let mut out = PathBuf::from("target/sim-render");
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = PathBuf::from(args.next().context("--out needs a directory")?),
            other => bail!("unknown argument {other}; usage: render [--out DIR]"),
        }
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    for kind in ObjectKind::ALL {
        let scenario = Scenario::default_for(kind);
        let mut world = World::new(&scenario)?;
        // A few control periods of motion so the shape is not the initial one.
        for _ in 0..20 {
            world.step(Vector3::new(-0.01, 0.005, 0.01), 0.1)?;
        }
        let camera = Camera::new(&scenario)?;
        let eye = camera.extrinsics().optical_center_world();
        // Cardboard halfway between the camera and the object's middle, offset sideways.
        let points = world.object_points(scenario.sample_points)?;
        let mid = points[points.len() / 2];
        let toward = mid + (eye - mid) * 0.45 + Vector3::new(0.04, 0.0, 0.02);
        let occluder = OccluderState::facing(Point3::from(toward.coords), &eye, 0.14, 0.18);
        for (tag, state) in [("clear", OccluderState::absent()), ("occluded", occluder)] {
            let frame = camera.render(&world, &state)?;
            let visible = frame.gt_visible.iter().filter(|v| **v).count();
            let stem = format!("{}_{tag}", kind.name());
            let rgb = RgbImage::from_raw(frame.width, frame.height, frame.rgb.clone())
                .context("rgb buffer size")?;
            rgb.save(out.join(format!("{stem}_rgb.png")))?;
            let depth: ImageBuffer<Luma<u16>, Vec<u16>> =
                ImageBuffer::from_raw(frame.width, frame.height, frame.depth_mm.clone())
                    .context("depth buffer size")?;
            depth.save(out.join(format!("{stem}_depth.png")))?;
            let vis = GrayImage::from_fn(frame.width, frame.height, |u, v| {
                let d = frame.depth_mm[(v * frame.width + u) as usize];
                if d == 0 {
                    Luma([0])
                } else {
                    // 0.25 m → 255, 1.5 m → 20.
                    let t = ((f64::from(d) / 1000.0 - 0.25) / 1.25).clamp(0.0, 1.0);
                    Luma([(255.0 - 235.0 * t) as u8])
                }
            });
            vis.save(out.join(format!("{stem}_depthvis.png")))?;
            println!(
                "{stem}: {visible}/{} ground-truth points visible, gripper at {:?}",
                frame.gt_visible.len(),
                world.gripper_position().coords.as_slice()
            );
        }
    }
    println!("wrote PNGs to {}", out.display());
    Ok(())
}
