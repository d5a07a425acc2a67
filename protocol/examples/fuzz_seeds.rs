//! Writes one valid encoding of every message into DIR, as the starting corpus of the
//! `decode` fuzz target:
//!
//! cargo run -p shapeservo-protocol --no-default-features --example fuzz_seeds -- fuzz/corpus/decode

use std::path::PathBuf;

fn main() -> std::io::Result<()> {
    let Some(dir) = std::env::args().nth(1).map(PathBuf::from) else {
        eprintln!("usage: fuzz_seeds DIR");
        std::process::exit(2);
    };
    std::fs::create_dir_all(&dir)?;
    let seeds = shapeservo_protocol::samples::all_encoded();
    for (i, bytes) in seeds.iter().enumerate() {
        std::fs::write(dir.join(format!("sample-{i:02}")), bytes)?;
    }
    println!("wrote {} seeds to {}", seeds.len(), dir.display());
    Ok(())
}
