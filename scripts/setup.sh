#!/usr/bin/env bash
# Installs what shapeservo needs on a fresh Debian machine, idempotently:
#   - Debian packages (fonts for plots, pkg-config, openssl for the TLS test certificates,
#     mold, the linker scripts/link uses, faketime for the layout test's skewed clock),
#   - PyTorch 2.11.0 (the version tch 0.24 is built against) into the project's
#     virtualenv: ./.venv, or $SHAPESERVO_VENV when set, and the interop tests' Python
#     readers (deploy/python/requirements.txt),
#   - cargo-nextest, if missing, and cargo-fuzz where a nightly toolchain is installed
#     (scripts/fuzz.sh).
# Source scripts/env.sh afterwards (the Makefile does both).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

say() { printf '[setup] %s\n' "$*"; }

need_apt=()
for pkg in pkg-config fonts-dejavu-core openssl mold faketime; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ "${#need_apt[@]}" -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    say "missing Debian packages: ${need_apt[*]} (run: sudo apt-get install ${need_apt[*]})"
    exit 1
  fi
  say "installing Debian packages: ${need_apt[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}"
fi

torch_version="2.11.0"
python="${PYTHON:-python3}"
venv="${SHAPESERVO_VENV:-$root/.venv}"
if [ ! -x "$venv/bin/python" ]; then
  say "creating virtualenv $venv"
  "$python" -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import torch, sys; sys.exit(0 if torch.__version__.split('+')[0] == '$torch_version' else 1)" 2>/dev/null; then
  say "installing torch==$torch_version into $venv (a large download, once)"
  "$venv/bin/pip" install --quiet --disable-pip-version-check "torch==$torch_version" numpy
fi

# The Python readers the interop tests check our recordings and messages with.
interop="$root/deploy/python/requirements.txt"
if ! "$venv/bin/python" -c "import mcap, jsonschema, foxglove_schemas_protobuf, rosbags, mcap_ros2, zenoh, websockets" 2>/dev/null; then
  say "installing the interop tests' Python readers into $venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$interop"
fi

if ! cargo nextest --version >/dev/null 2>&1; then
  say "installing cargo-nextest"
  cargo install --locked cargo-nextest
fi
if cargo +nightly --version >/dev/null 2>&1 && ! cargo fuzz --version >/dev/null 2>&1; then
  say "installing cargo-fuzz"
  cargo install --locked cargo-fuzz
fi
say "ready"
