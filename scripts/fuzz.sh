#!/usr/bin/env bash
# Builds every fuzz target (fuzz/, cargo-fuzz on the nightly toolchain) and runs each for
# SECONDS (default 30), starting from its committed seeds (fuzz/seeds/TARGET). What
# a run finds is kept in a scratch corpus, not in the repository. A crash fails the script;
# its input is under fuzz/artifacts/TARGET/.
#
#   scripts/fuzz.sh [SECONDS] [TARGET ...]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
. scripts/env.sh
seconds="${1:-30}"
shift || true
if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "[fuzz] no nightly toolchain: cargo-fuzz needs one" >&2
  exit 1
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "[fuzz] installing cargo-fuzz"
  cargo install --locked cargo-fuzz
fi
if [ "$#" -gt 0 ]; then targets=("$@"); else mapfile -t targets < <(cargo fuzz list); fi
echo "[fuzz] building ${targets[*]}"
cargo +nightly fuzz build
# The model package target links libtorch, which its binary finds through this path
# (the workspace's own binaries carry an rpath instead).
torch_lib="$("$VIRTUAL_ENV/bin/python" -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))')"
export LD_LIBRARY_PATH="$torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT
for target in "${targets[@]}"; do
  mkdir -p "$scratch/$target"
  log="$scratch/$target.log"
  echo "[fuzz] $target for ${seconds} s"
  # -max_len: the largest seed (a model package's body) plus room to grow.
  if ! cargo +nightly fuzz run "$target" "$scratch/$target" "fuzz/seeds/$target" -- \
      -max_total_time="$seconds" -max_len=65536 -rss_limit_mb=4096 -print_final_stats=1 >"$log" 2>&1; then
    tail -n 60 "$log"
    echo "[fuzz] $target FAILED: see fuzz/artifacts/$target/" >&2
    exit 1
  fi
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1)
  echo "[fuzz] $target: ${runs:-?} runs in ${seconds} s, ${cov:-cov: ?}, 0 crashes"
done
