#!/usr/bin/env bash
# The test command: builds the workspace once and runs every test in it, but the live
# view's (`make test-viz`, which adds the rerun SDK to the build).
#
# One `cargo build --all-targets` builds the libraries, the binaries (the compose scenario
# runs them), the tests, the benches and the examples with one feature resolution and one
# profile; `cargo nextest run` and the doc tests then find everything built. Each step
# reports how long it took.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
step_start=$SECONDS
step() {
  local now=$SECONDS
  printf '[test] %s: %d s\n' "$1" "$(( now - step_start ))"
  step_start=$now
}
scripts/setup.sh
. scripts/env.sh
step "set-up"
cargo build --quiet --profile test --workspace --exclude shapeservo-viz --all-targets
step "build"
cargo nextest run --workspace --exclude shapeservo-viz --no-fail-fast "$@"
# Doc tests are not run by nextest.
cargo test --workspace --exclude shapeservo-viz --doc --quiet
step "tests"
# The docker compose scenario (deploy/compose/): the nodes as six containers on separate
# networks, through seven fault phases, on the binaries the test build just made.
# CI sets SHAPESERVO_COMPOSE=required, so that a machine without a Docker engine fails
# instead of skipping it.
if docker info >/dev/null 2>&1 && command -v docker-compose >/dev/null; then
  SHAPESERVO_BIN="${CARGO_TARGET_DIR:-$root/target}/debug" deploy/compose/scenario.sh
  step "compose scenario"
elif [ "${SHAPESERVO_COMPOSE:-}" = required ]; then
  echo "[test] the compose scenario is required, but no Docker engine with docker-compose answers" >&2
  exit 1
else
  echo "[test] no Docker engine with docker-compose here: deploy/compose/scenario.sh was not run"
fi
