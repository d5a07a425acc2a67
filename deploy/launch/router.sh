#!/usr/bin/env bash
# The Zenoh router every node connects to (the GPU server in the lab guide).
# Extra arguments go to `shapeservo router` (for example --config deploy/zenoh/router.json5).
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/common.sh"
need shapeservo router
# ROUTER_LISTEN, not SHAPESERVO_LISTEN: that one is every node's own --listen.
listen="${ROUTER_LISTEN:-tcp/0.0.0.0:7447}"
exec "$bin/shapeservo" router -l "$listen" --no-multicast-scouting "$@"
