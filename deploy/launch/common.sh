# Shared by the launch scripts: where the router is, which cell, where the binaries are.
#   SHAPESERVO_ROUTER  the router's endpoint (default tcp/127.0.0.1:7447)
#   SHAPESERVO_CELL    the workcell (default cell1)
#   SHAPESERVO_BIN     the folder with the release binaries (default target/release)
# A node's login comes from SHAPESERVO_ZENOH_USER / SHAPESERVO_ZENOH_PASSWORD (the env files
# of deploy/security/make-credentials.sh), its Zenoh config from SHAPESERVO_ZENOH_CONFIG.
# Each script needs only its own binary: `scripts/setup-role.sh ROLE` builds a machine's.
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
router="${SHAPESERVO_ROUTER:-tcp/127.0.0.1:7447}"
cell="${SHAPESERVO_CELL:-cell1}"
bin="${SHAPESERVO_BIN:-${CARGO_TARGET_DIR:-$root/target}/release}"
zenoh_flags=(--mode client -e "$router" --no-multicast-scouting --cell "$cell")

# need BINARY ROLE: stops with the command that builds it when it is missing.
need() {
  if [ ! -x "$bin/$1" ]; then
    echo "missing $bin/$1: build it with 'scripts/setup-role.sh $2'" >&2
    exit 1
  fi
}
