#!/usr/bin/env bash
# One lab machine's share of a cell: installs and builds only what its role runs.
#
#   scripts/setup-role.sh ROLE [--dry-run]
#
#   router     shapeservo (the router, and the operator's tools), for a router of its own
#   robot      edge-robot, planner, shapeservo (the router too, in the lab guide): no
#              libtorch (none of them links it)
#   camera     edge-camera with --features realsense (librealsense2 and its udev rules),
#              shapeservo
#   predictor  PyTorch in the virtualenv (libtorch), gpu-predictor, shapeservo
#
# --dry-run prints what it would install and build, and does nothing. The binaries go to
# target/release (or $CARGO_TARGET_DIR/release), where deploy/launch/*.sh look for them.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

role="${1:-}"
dry_run=false
[ "${2:-}" = "--dry-run" ] && dry_run=true
say() { printf '[setup-role] %s\n' "$*"; }
run() {
  if $dry_run; then
    printf '+ %s\n' "$*"
  else
    "$@"
  fi
}

apt_packages=(pkg-config openssl mold)
builds=()
case "$role" in
  router) builds=("-p shapeservo --bin shapeservo") ;;
  robot) builds=("-p shapeservo-edge-robot --bin edge-robot" "-p shapeservo-planner --bin planner" "-p shapeservo --bin shapeservo") ;;
  camera)
    apt_packages+=(librealsense2-dev librealsense2-utils librealsense2-udev-rules)
    builds=("-p shapeservo-edge-camera --bin edge-camera --features realsense" "-p shapeservo --bin shapeservo") ;;
  predictor) builds=("-p shapeservo-gpu-predictor --bin gpu-predictor" "-p shapeservo --bin shapeservo") ;;
  *)
    echo "usage: scripts/setup-role.sh router|robot|camera|predictor [--dry-run]" >&2
    exit 2 ;;
esac

missing=()
for pkg in "${apt_packages[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ "$role" = camera ] && [ "${#missing[@]}" -gt 0 ] && [ ! -f /etc/apt/sources.list.d/librealsense.list ]; then
  # librealsense2 is not in Debian; Intel publishes it for Ubuntu (jammy, noble).
  say "adding Intel's librealsense apt repository (Ubuntu)"
  run mkdir -p /etc/apt/keyrings
  run sh -c 'curl -sSf https://librealsense.intel.com/Debian/librealsense.pgp > /etc/apt/keyrings/librealsense.pgp'
  run sh -c 'echo "deb [signed-by=/etc/apt/keyrings/librealsense.pgp] https://librealsense.intel.com/Debian/apt-repo $(. /etc/os-release; echo "$VERSION_CODENAME") main" > /etc/apt/sources.list.d/librealsense.list'
fi
if [ "${#missing[@]}" -gt 0 ]; then
  say "installing ${missing[*]}"
  run apt-get update -qq
  run env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi
if [ "$role" = camera ]; then
  # The udev rules give the camera's USB device to users, not only root.
  run udevadm control --reload-rules
  run udevadm trigger
fi

if [ "$role" = predictor ]; then
  # PyTorch (and so libtorch) only where the SPN runs: scripts/setup.sh's virtualenv.
  run scripts/setup.sh
  # shellcheck source=env.sh
  $dry_run || . scripts/env.sh
fi
for build in "${builds[@]}"; do
  # shellcheck disable=SC2086
  run cargo build --release --locked $build
done

release="${CARGO_TARGET_DIR:-$root/target}/release"
if ! $dry_run && [ "$role" != predictor ]; then
  for b in edge-robot planner edge-camera shapeservo; do
    if [ -x "$release/$b" ] && ldd "$release/$b" 2>/dev/null | grep -q libtorch; then
      echo "$release/$b links libtorch: the $role role must not need it" >&2
      exit 1
    fi
  done
fi
say "$role: built into $release; start it with deploy/launch/ (deploy/README.md)"
