#!/usr/bin/env bash
# Runs the test suite (nextest, no retries) up to N times in a row (default 20), stopping
# at the first failing run, and says how many passed. Needs the test build
# (`make test`, or `cargo build --profile test --workspace --exclude shapeservo-viz --all-targets`).
#
#   scripts/stability.sh [N]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
. scripts/env.sh
runs="${1:-20}"
for i in $(seq 1 "$runs"); do
  start=$SECONDS
  if ! cargo nextest run --cargo-profile test --workspace --exclude shapeservo-viz --retries 0 --no-fail-fast \
      --hide-progress-bar --status-level fail --final-status-level fail > "${TMPDIR:-/tmp}/stability-$i.log" 2>&1; then
    echo "[stability] run $i FAILED after $(( i - 1 )) in a row passed; log in ${TMPDIR:-/tmp}/stability-$i.log"
    grep -E "^\s+(FAIL|TIMEOUT|SIGSEGV|SIGABRT)" "${TMPDIR:-/tmp}/stability-$i.log" | sort -u || true
    exit 1
  fi
  echo "[stability] run $i passed ($(grep -o '[0-9]* tests run' "${TMPDIR:-/tmp}/stability-$i.log" | head -1), $(( SECONDS - start )) s)"
done
echo "[stability] $runs runs in a row passed"
