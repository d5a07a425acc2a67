//! Training data from the simulator's motor babbling (feature `sim`), babbled on every
//! core at once.

use anyhow::Context;
use shapeservo_sim::{babble, BabbleSample, ObjectKind, Scenario};

use crate::dataset::Sample;

/// Transitions babbled per chunk; chunks run in parallel, each from its own seed.
pub const BABBLE_CHUNK: usize = 1000;

/// `samples` babbling transitions of `scenario`, in chunks of [`BABBLE_CHUNK`] babbled on
/// every core at once. Chunk 0 is seeded with `seed` (so that up to one chunk is what
/// `babble(scenario, samples, seed)` gives), chunk i with a seed derived from it; the
/// result depends on neither the core count nor the scheduling.
pub fn babble_parallel(scenario: &Scenario, samples: usize, seed: u64) -> anyhow::Result<Vec<BabbleSample>> {
    let chunks: Vec<(usize, u64)> = (0..samples.div_ceil(BABBLE_CHUNK))
        .map(|i| {
            let len = BABBLE_CHUNK.min(samples - i * BABBLE_CHUNK);
            (len, seed.wrapping_add((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)))
        })
        .collect();
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get()).min(chunks.len()).max(1);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut parts: Vec<(usize, anyhow::Result<Vec<BabbleSample>>)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&(len, chunk_seed)) = chunks.get(i) else { break done };
                        done.push((i, babble(scenario, len, chunk_seed).map_err(anyhow::Error::from)));
                    }
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().unwrap_or_default()).collect()
    });
    anyhow::ensure!(parts.len() == chunks.len(), "a babbling worker panicked");
    parts.sort_by_key(|(i, _)| *i);
    let mut out = Vec::with_capacity(samples);
    for (i, part) in parts {
        out.extend(part.with_context(|| format!("babbling chunk {i}"))?);
    }
    Ok(out)
}

/// The predictor's samples from the sim's transitions.
pub fn to_samples(raw: &[BabbleSample]) -> Vec<Sample> {
    raw.iter().map(|s| Sample::from_points(&s.c_k, &s.r_k, &s.u_k, &s.c_next)).collect()
}

/// The sim's object of a trainer's object name (cable, loop, sheet), and the shape kind
/// a model of it is trained for.
pub fn object(name: &str) -> anyhow::Result<(ObjectKind, &'static str)> {
    Ok(match name {
        "cable" => (ObjectKind::Cable, "centerline"),
        "loop" => (ObjectKind::Loop, "contour"),
        "sheet" => (ObjectKind::Sheet, "surface"),
        other => anyhow::bail!("unknown object {other:?}: cable, loop or sheet"),
    })
}

/// The sim's default scenario of `kind`, sampled as §VII-C does: N = 64 for curves, 32
/// for surfaces.
pub fn default_scenario(kind: ObjectKind) -> Scenario {
    let mut scenario = Scenario::default_for(kind);
    if kind == ObjectKind::Sheet {
        scenario.sample_points = 32;
    }
    scenario
}
