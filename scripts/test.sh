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
# `shapeservo viz` is behind the `viz` feature (the rerun SDK); its glue in the shapeservo
# binary is type-checked here, the view itself is tested in the workspace run below.
cargo check --quiet -p shapeservo --features viz
# The node binaries too (the compose scenario runs them), with the test build's profile so
# that both share one build.
cargo build --quiet --profile test --workspace --bins
cargo nextest run --workspace --no-fail-fast "$@"
# Doc tests are not run by nextest.
cargo test --workspace --doc --quiet
# The docker compose scenario (deploy/compose/): the five nodes as containers on separate
# networks, through six fault phases, on the binaries the test build just made.
# CI sets SHAPESERVO_COMPOSE=required, so that a machine without a Docker engine fails
# instead of skipping it.
if docker info >/dev/null 2>&1 && command -v docker-compose >/dev/null; then
  SHAPESERVO_BIN="${CARGO_TARGET_DIR:-$root/target}/debug" deploy/compose/scenario.sh
elif [ "${SHAPESERVO_COMPOSE:-}" = required ]; then
  echo "[test] the compose scenario is required, but no Docker engine with docker-compose answers" >&2
  exit 1
else
  echo "[test] no Docker engine with docker-compose here: deploy/compose/scenario.sh was not run"
fi
