#!/usr/bin/env bash
# The planner (robot PC, next to the robot edge). Writes its run log to RUN_LOG.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/common.sh"
need planner robot
config="${PLANNER_CONFIG:-$root/deploy/nodes/planner-cable.json}"
run_log="${RUN_LOG:-runs/planner.jsonl}"
mkdir -p "$(dirname "$run_log")"
exec "$bin/planner" --planner-config "$config" --run-log "$run_log" "${zenoh_flags[@]}" "$@"
