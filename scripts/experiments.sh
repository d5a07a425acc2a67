#!/usr/bin/env bash
# The paper's evaluation on the simulated world: builds the shapeservo command and its
# experiment runner, then runs `shapeservo experiment --all` (or the arguments given).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh
. scripts/env.sh
cargo build --release --quiet -p shapeservo -p shapeservo-experiments
if [ "$#" -eq 0 ]; then set -- --all; fi
"${CARGO_TARGET_DIR:-target}/release/shapeservo" experiment "$@"
