#!/usr/bin/env bash
# Builds the compose scenario's two images without a registry: each is a root filesystem
# that holds the node binaries and exactly the shared libraries they load (as ldd
# resolves them on this machine, at the same paths), imported with `docker import`.
#
#   shapeservo-node:TAG       shapeservo (the router and CLI), edge-robot, edge-camera, planner
#   shapeservo-predictor:TAG  gpu-predictor, with libtorch from the project's virtualenv
#
#   deploy/compose/build-images.sh BIN_DIR     (TAG: $SHAPESERVO_IMAGE_TAG, default local)
#
# BIN_DIR holds the built binaries (target/debug or target/release). An image whose
# inputs have not changed is kept: its label carries a digest of every file put in it.
set -euo pipefail
bin="${1:?usage: build-images.sh BIN_DIR}"
tag="${SHAPESERVO_IMAGE_TAG:-local}"
say() { printf '[images] %s\n' "$*"; }
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

# The files a binary needs at run time: itself, its ELF interpreter and its libraries.
runtime_files() {
  local exe="$1"
  ldd "$exe" | awk '
    /=> not found/ { print "MISSING " $1; next }
    $2 == "=>" && $3 ~ /^\// { print $3; next }
    $1 ~ /^\// { print $1 }'
}

build_image() {
  local name="$1"; shift
  local files=() exe f
  for exe in "$@"; do
    [ -x "$bin/$exe" ] || { echo "missing $bin/$exe (build the workspace first)" >&2; exit 1; }
    while read -r f; do
      case "$f" in MISSING*) echo "$bin/$exe: library ${f#MISSING } not found" >&2; exit 1 ;; esac
      files+=("$f")
    done < <(runtime_files "$bin/$exe")
  done
  mapfile -t files < <(printf '%s\n' "${files[@]}" | sort -u)
  # The digest covers the binaries and libraries, so an unchanged image is not rebuilt.
  local digest
  digest="$( { for exe in "$@"; do sha256sum "$bin/$exe"; done; for f in "${files[@]}"; do sha256sum "$(readlink -f "$f")"; done; } \
    | sha256sum | cut -c1-16)"
  local image="shapeservo-$name:$tag"
  if [ "$(docker image inspect -f '{{ index .Config.Labels "shapeservo.inputs" }}' "$image" 2>/dev/null || true)" = "$digest" ]; then
    say "$image is up to date ($digest)"
    return
  fi
  local root="$work/$name"
  mkdir -p "$root/bin" "$root/etc" "$root/tmp" "$root/run/shapeservo" "$root/var/log/shapeservo"
  chmod 1777 "$root/tmp"
  for exe in "$@"; do
    # Debug information is not needed to run, and is most of a debug build's size.
    objcopy --strip-debug "$bin/$exe" "$root/bin/$exe"
  done
  for f in "${files[@]}"; do
    mkdir -p "$root$(dirname "$f")"
    cp -L "$f" "$root$f"
  done
  # Name lookup of the other containers (Docker's DNS) through glibc.
  printf 'hosts: files dns\n' > "$root/etc/nsswitch.conf"
  printf 'root:x:0:0:root:/:/bin/false\nnobody:x:65534:65534:nobody:/:/bin/false\n' > "$root/etc/passwd"
  say "importing $image ($(du -sh "$root" | cut -f1), ${#files[@]} libraries)"
  tar -C "$root" -c . | docker import \
    --change 'ENV PATH=/bin' \
    --change "LABEL shapeservo.inputs=$digest" \
    - "$image" >/dev/null
  rm -rf "$root"
  say "built $image ($digest)"
}

build_image node shapeservo edge-robot edge-camera planner
build_image predictor gpu-predictor
