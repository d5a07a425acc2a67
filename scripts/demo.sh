#!/usr/bin/env bash
# The main job: builds the shapeservo command and runs its demo.
#
# It builds with the test profile, as `make test` does (dependencies unoptimised, the
# per-frame crates at opt-level 2): a fresh clone then compiles far less than a release
# build before the demo starts, and the demo still keeps its 10 Hz. For a lab's cell, build
# the nodes with `--release` (deploy/README.md).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh
. scripts/env.sh
# The predictor node and the trainer (they link libtorch) are separate programs.
cargo build --profile test --quiet -p shapeservo -p shapeservo-gpu-predictor --bins
"${CARGO_TARGET_DIR:-target}/debug/shapeservo" demo "$@"
