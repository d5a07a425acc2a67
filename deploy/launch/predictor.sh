#!/usr/bin/env bash
# The SPN service (GPU server). MODEL is a package written by the predictor's training.
set -euo pipefail
. "$(dirname "${BASH_SOURCE[0]}")/common.sh"
need gpu-predictor predictor
: "${MODEL:?set MODEL to a model package (.spn)}"
exec "$bin/gpu-predictor" --model "$MODEL" --cells "$cell" "${zenoh_flags[@]}" "$@"
