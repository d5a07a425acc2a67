#!/usr/bin/env bash
# The docker compose scenario: one cell as six containers on separate networks
# (docker-compose.yml), driven through seven fault phases by shapeservo-compose-check,
# which asserts each one and prints what it measured:
#   1. the task converges;
#   2. the two predictors are killed one after the other while the camera is covered:
#      with one left, every covered frame is still filled by a prediction; with none,
#      the planner falls back with no tick missing a command; predictions resume once
#      they are started again;
#   3. the robot's container is cut off its network while the planner's commands are
#      valid longer than the watchdog: the watchdog stops it within its period, and it
#      follows the planner again once reconnected;
#   4. the router restarts: the robot holds still while it is down, and every stream is
#      back within 5 s, with no node restarted;
#   5. a model is hot-swapped on each predictor during a task: no prediction lost;
#   6. the viewer's login forges commands, an e-stop release and a model push: none has
#      any effect; a client with no login is refused;
#   7. the camera restarts (the camera PC rebooted): the planner stops the arm within its
#      blind limit, the arm holds still, and the task goes on once the camera is back.
# Every phase ends on a converged task whose error the camera's clear view confirms.
#
#   deploy/compose/scenario.sh [--keep]
#
# --keep leaves the containers running afterwards. It needs the workspace built
# (`cargo build --workspace --bins`, or the test build) and a Docker engine with
# docker-compose. Environment:
#   SHAPESERVO_BIN           the binaries (default $CARGO_TARGET_DIR/debug, or target/debug)
#   SHAPESERVO_MODELS        where the two model packages are kept, trained on first use
#                            (default runs/models)
#   SHAPESERVO_ROUTER_PORT   the router's port on this machine's loopback (default 17447)
#   SHAPESERVO_COMPOSE_OUT   figures and container logs (default runs/compose)
#   SHAPESERVO_ROBOT_CONFIG  the robot edge's node config the container mounts (default
#                            edge-robot/config/edge-robot.node.sim.json)
#   SHAPESERVO_PLANNER_CONFIG  the planner's config it mounts (default
#                            deploy/compose/config/planner.json)
#   SHAPESERVO_ROUTER_CONFIG the router's config it mounts (default deploy/zenoh/router-acl.json5)
#   SHAPESERVO_SWAP_MODEL    the package pushed in phase 5 (default the second trained model)
#   SHAPESERVO_COMPOSE_PHASES  the phases to run, e.g. 3 or 1,3 (default all seven)
#   SHAPESERVO_SECOND_PREDICTOR_CELLS  the cells the second predictor serves (default
#                            compose, the cell; another name leaves it idle)
# The phases read their limits (watchdog, speed, command validity, threshold) from the
# two mounted configs; deploy/README.md shows each phase failing on a worse config.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
keep=false
for arg in "$@"; do
  case "$arg" in
    --keep) keep=true ;;
    *) echo "usage: deploy/compose/scenario.sh [--keep]" >&2; exit 2 ;;
  esac
done
say() { printf '[compose] %s\n' "$*"; }

here=deploy/compose
run="$here/run"
project="${SHAPESERVO_COMPOSE_PROJECT:-shapeservo}"
bin="${SHAPESERVO_BIN:-${CARGO_TARGET_DIR:-$root/target}/debug}"
models="${SHAPESERVO_MODELS:-runs/models}"
out="${SHAPESERVO_COMPOSE_OUT:-runs/compose}"
export SHAPESERVO_ROUTER_PORT="${SHAPESERVO_ROUTER_PORT:-17447}"
# Absolute, for docker-compose (which resolves relative paths from its file's folder).
abs() { case "$1" in /*) echo "$1" ;; *) echo "$root/$1" ;; esac; }
export SHAPESERVO_ROBOT_CONFIG="$(abs "${SHAPESERVO_ROBOT_CONFIG:-edge-robot/config/edge-robot.node.sim.json}")"
export SHAPESERVO_PLANNER_CONFIG="$(abs "${SHAPESERVO_PLANNER_CONFIG:-deploy/compose/config/planner.json}")"
export SHAPESERVO_ROUTER_CONFIG="$(abs "${SHAPESERVO_ROUTER_CONFIG:-deploy/zenoh/router-acl.json5}")"
phases="${SHAPESERVO_COMPOSE_PHASES:-}"

docker info >/dev/null 2>&1 || { echo "the compose scenario needs a running Docker engine (docker info failed)" >&2; exit 1; }
command -v docker-compose >/dev/null || { echo "the compose scenario needs docker-compose" >&2; exit 1; }
for b in shapeservo edge-robot edge-camera planner gpu-predictor shapeservo-train shapeservo-compose-check; do
  [ -x "$bin/$b" ] || { echo "missing $bin/$b: build the workspace first (cargo build --workspace --bins)" >&2; exit 1; }
done
compose() { docker-compose -f "$here/docker-compose.yml" -p "$project" "$@"; }

# Two models: the one the predictor starts with and the one swapped in during phase 5.
mkdir -p "$models"
# The trainer keeps them in $models/cache under a hash of their recipe, and trains only
# what is not there.
train() {
  local file="$1" seed="$2" samples="$3" seconds="$4"
  say "model $file (seed $seed, $samples babbling transitions, up to $seconds s of training when not cached)"
  OMP_NUM_THREADS=2 "$bin/shapeservo-train" --object cable --seed "$seed" --samples "$samples" --seconds "$seconds" \
    --cache "$models/cache" --out "$file"
}
train "$models/compose-v1.spn" 1 1000 60
train "$models/compose-v2.spn" 2 500 30

# What the containers are given: fresh logins, the sim scenario, the first model.
compose down --remove-orphans --timeout 2 >/dev/null 2>&1 || true
rm -rf "$run"
mkdir -p "$run/shared/models" "$run/logs" "$out"
deploy/security/make-credentials.sh "$run/security" >/dev/null
for env in "$run"/security/*.env; do
  sed 's/^export //' "$env" > "${env%.env}.compose.env"
done
"$bin/shapeservo-compose-check" scenario > "$run/shared/cable.json"
cp "$models/compose-v1.spn" "$run/shared/models/v1.spn"

"$here/build-images.sh" "$bin"

finish() {
  local status=$?
  compose logs --no-color --timestamps > "$out/containers.log" 2>&1 || true
  cp "$run/logs/planner.jsonl" "$out/planner.jsonl" 2>/dev/null || true
  if [ "$keep" = true ]; then
    say "left running (project $project); stop with: docker-compose -f $here/docker-compose.yml -p $project down"
  else
    compose down --remove-orphans --timeout 2 >/dev/null 2>&1 || true
  fi
  if [ "$status" -ne 0 ]; then
    say "FAILED; the containers' logs are in $out/containers.log"
  fi
  exit "$status"
}
trap finish EXIT
say "starting the six containers"
compose up -d
"$bin/shapeservo-compose-check" run \
  --router "tcp/127.0.0.1:$SHAPESERVO_ROUTER_PORT" \
  --credentials "$run/security" \
  --scenario "$run/shared/cable.json" \
  --swap-model "${SHAPESERVO_SWAP_MODEL:-$models/compose-v2.spn}" \
  --first-model "$models/compose-v1.spn" \
  --robot-config "$SHAPESERVO_ROBOT_CONFIG" \
  --planner-config "$SHAPESERVO_PLANNER_CONFIG" \
  ${phases:+--phases "$phases"} \
  --compose-file "$here/docker-compose.yml" \
  --project "$project" \
  --out "$out"
