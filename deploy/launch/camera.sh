#!/usr/bin/env bash
# The camera edge (camera PC). CAMERA_SOURCE (or --source as the first arguments) picks
# where frames come from:
#   remote-sim (default)  render the robot edge's sim world, with the sim's colours
#   sim                   a world of its own (a sim scenario; for tests of the camera alone)
#   realsense[:SERIAL]    a RealSense (D455) by serial number (built with --features realsense:
#                         scripts/setup-role.sh camera); needs CAMERA_CONFIG
#   replay:DIR            a folder recorded with the camera edge's recorder
# CAMERA_CONFIG is the camera edge's node config (colours, shape, filters); CAMERA_ID its id;
# REALSENSE_CONFIG the RealSense's stream mode, depth preset, depth filters and warm-up.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/common.sh"
need edge-camera camera
source_spec="${CAMERA_SOURCE:-remote-sim}"
if [ "${1:-}" = "--source" ] && [ $# -ge 2 ]; then
  source_spec="$2"
  shift 2
fi
source_flags=()
case "$source_spec" in
  remote-sim | sim) source_flags=(--source "$source_spec") ;;
  realsense) source_flags=(--source realsense) ;;
  realsense:*) source_flags=(--source realsense --serial "${source_spec#realsense:}") ;;
  replay:*) source_flags=(--source replay --replay "${source_spec#replay:}") ;;
  *)
    echo "CAMERA_SOURCE $source_spec: expected remote-sim, sim, realsense[:SERIAL] or replay:DIR" >&2
    exit 2 ;;
esac
config_flags=()
if [ -n "${CAMERA_CONFIG:-}" ]; then
  config_flags=(--node-config "$CAMERA_CONFIG")
elif [[ "$source_spec" == realsense* ]]; then
  echo "a RealSense needs CAMERA_CONFIG: the object's colours and the shape to extract are the cell's own" >&2
  exit 2
fi
if [ -n "${REALSENSE_CONFIG:-}" ]; then
  if [[ "$source_spec" != realsense* ]]; then
    echo "REALSENSE_CONFIG is for CAMERA_SOURCE=realsense[:SERIAL], not $source_spec" >&2
    exit 2
  fi
  config_flags+=(--realsense-config "$REALSENSE_CONFIG")
fi
exec "$bin/edge-camera" "${source_flags[@]}" "${config_flags[@]}" --camera "${CAMERA_ID:-camera}" "${zenoh_flags[@]}" "$@"
