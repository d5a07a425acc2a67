#!/usr/bin/env bash
# The live view's tests (viz/): the rerun SDK is about a third of a workspace build, so it
# stays out of `make test` and is built and tested here. workspace-hack/ gives every crate
# the two builds share the same features in both, so after `make test` this compiles only
# the rerun SDK and the viz crate (scripts/feature-union.sh checks that it stays so).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh
. scripts/env.sh
start=$SECONDS
cargo build --quiet --profile test --workspace --all-targets
printf '[test-viz] build: %d s\n' "$(( SECONDS - start ))"
cargo nextest run --workspace --no-fail-fast -E 'package(shapeservo-viz)' "$@"
