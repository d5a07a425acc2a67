#!/usr/bin/env bash
# The camera edge (camera PC). With the sim, it renders the robot edge's world
# (--source remote-sim) with the sim's colours; give --node-config for a real camera.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/common.sh"
exec "$bin/edge-camera" --source remote-sim --camera "${CAMERA_ID:-camera}" "${zenoh_flags[@]}" "$@"
