# Shared by the launch scripts: where the router is, which cell, where the binaries are.
#   SHAPESERVO_ROUTER  the router's endpoint (default tcp/127.0.0.1:7447)
#   SHAPESERVO_CELL    the workcell (default cell1)
#   SHAPESERVO_BIN     the folder with the release binaries (default target/release)
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
router="${SHAPESERVO_ROUTER:-tcp/127.0.0.1:7447}"
cell="${SHAPESERVO_CELL:-cell1}"
bin="${SHAPESERVO_BIN:-${CARGO_TARGET_DIR:-$root/target}/release}"
zenoh_flags=(--mode client -e "$router" --no-multicast-scouting --cell "$cell")
for b in shapeservo edge-robot edge-camera planner gpu-predictor; do
  if [ ! -x "$bin/$b" ]; then
    echo "missing $bin/$b: build with 'source scripts/env.sh && cargo build --release --workspace --bins'" >&2
    exit 1
  fi
done
