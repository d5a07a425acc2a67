#!/usr/bin/env bash
# The robot edge (robot PC). ROBOT_CONFIG picks the driver: the sim cable by default,
# edge-robot/config/edge-robot.node.ur.json for a UR arm over RTDE.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/common.sh"
need edge-robot robot
config="${ROBOT_CONFIG:-$root/edge-robot/config/edge-robot.node.sim.json}"
exec "$bin/edge-robot" --node-config "$config" "${zenoh_flags[@]}" "$@"
