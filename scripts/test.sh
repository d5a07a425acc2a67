#!/usr/bin/env bash
# The test command: builds the workspace's tests once and runs them all with nextest.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh
. scripts/env.sh
# Type-check the RealSense source against realsense-sys's docs-only bindings, since
# librealsense2 is not packaged by Debian.
if grep -q '^realsense-docs-only' edge-camera/Cargo.toml 2>/dev/null; then
  cargo check --quiet -p shapeservo-edge-camera --features realsense-docs-only
fi
cargo nextest run --workspace --no-fail-fast "$@"
# Doc tests are not run by nextest.
cargo test --workspace --doc --quiet
