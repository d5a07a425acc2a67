//! No code: this crate's manifest lists dependency features (see `Cargo.toml`).
