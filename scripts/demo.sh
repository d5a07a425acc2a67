#!/usr/bin/env bash
# The main job: builds the shapeservo command and runs its demo.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh
. scripts/env.sh
# The predictor node and the trainer (they link libtorch) are separate programs.
cargo build --release --quiet -p shapeservo -p shapeservo-gpu-predictor
"${CARGO_TARGET_DIR:-target}/release/shapeservo" demo "$@"
