#!/usr/bin/env bash
# The Zenoh router every node connects to (the robot PC in the lab guide, so that the
# planner's commands reach the robot edge without leaving that machine).
# Extra arguments go to `shapeservo router` (for example --config deploy/zenoh/router.json5).
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/common.sh"
need shapeservo router
# ROUTER_LISTEN, not SHAPESERVO_LISTEN: that one is every node's own --listen.
listen="${ROUTER_LISTEN:-tcp/0.0.0.0:7447}"
exec "$bin/shapeservo" router -l "$listen" --no-multicast-scouting "$@"
