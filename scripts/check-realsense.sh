#!/usr/bin/env bash
# Type-checks the RealSense source (edge-camera, feature `realsense`) against realsense-sys's
# docs-only bindings, since librealsense2 is not packaged by Debian: binaries built this
# way cannot open a device, so this is a check, not a build. A type-check needs the
# metadata of the camera crate's whole dependency tree, which a build does not leave
# behind, so it passes over those crates once more (metadata only; build scripts and
# proc-macros come from `make test`'s build, hence the test profile). CI runs it after
# `make test`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh
. scripts/env.sh
start=$SECONDS
cargo check --quiet --profile test -p shapeservo-edge-camera --features realsense-docs-only
printf '[check-realsense] the RealSense source type-checks (%d s)\n' "$(( SECONDS - start ))"
