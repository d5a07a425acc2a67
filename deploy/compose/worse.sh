#!/usr/bin/env bash
# Shows that the compose phases can fail: each phase runs once more against a cell whose
# fault is made worse, and must fail, with the message that names that fault. Passes only
# if every one of them fails as expected.
#
#   deploy/compose/worse.sh [PHASE ...]      (default: 1 2 3 4 5 6 7)
#
#   1  the robot edge's speed limit at 0.001 m/s: the task cannot converge in time;
#   2  the second predictor serving another cell: once the first is killed, covered
#      frames are held instead of filled by a prediction;
#   3  the watchdog at 5 s: the arm runs on its last command until it expires, past the
#      cell's stop requirement;
#   4  the same watchdog, over the router's restart;
#   5  a package for another object (the loop) pushed in the swap: the predictor refuses it;
#   6  a router config that lets the viewer put commands: a forged command reaches the arm;
#   7  the planner's blind limit at 6 s: the arm runs on dead reckoning past the cell's
#      requirement when the camera is gone.
# Needs what deploy/compose/scenario.sh needs; each run takes one to five minutes.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
bin="${SHAPESERVO_BIN:-${CARGO_TARGET_DIR:-$root/target}/debug}"
models="${SHAPESERVO_MODELS:-runs/models}"
out="${SHAPESERVO_COMPOSE_OUT:-runs/compose}-worse"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
phases=("$@")
[ "${#phases[@]}" -gt 0 ] || phases=(1 2 3 4 5 6 7)

robot="edge-robot/config/edge-robot.node.sim.json"
planner="deploy/compose/config/planner.json"
edit_json() { # FILE PYTHON_STATEMENT OUT
  python3 -c "import json,sys; c=json.load(open(sys.argv[1])); $2; json.dump(c, open(sys.argv[3], 'w'), indent=1)" "$1" "$2" "$3"
}

status=0
for phase in "${phases[@]}"; do
  env=()
  case "$phase" in
    1) edit_json "$robot" "c['safety']['max_speed_mps']=[0.001]*3; c['safety']['max_accel_mps2']=0.01" "$work/robot.json"
       env=(SHAPESERVO_ROBOT_CONFIG="$work/robot.json"); expect="did not converge" ;;
    2) env=(SHAPESERVO_SECOND_PREDICTOR_CELLS=elsewhere); expect="were not filled by a prediction" ;;
    3|4) edit_json "$robot" "c['safety']['watchdog_period_s']=5.0" "$work/robot.json"
       env=(SHAPESERVO_ROBOT_CONFIG="$work/robot.json"); expect="the cell requires" ;;
    5) if [ ! -s "$models/compose-loop.spn" ]; then
         OMP_NUM_THREADS=2 "$bin/shapeservo-train" --object loop --seed 3 --samples 100 --seconds 2 --force --out "$models/compose-loop.spn"
       fi
       env=(SHAPESERVO_SWAP_MODEL="$models/compose-loop.spn"); expect="refused the model" ;;
    6) sed 's/{ rules: \["planner-publishes", "planner-is-alive"\], subjects: \["planner"\] }/{ rules: ["planner-publishes", "planner-is-alive"], subjects: ["planner", "viewer"] }/' \
         deploy/zenoh/router-acl.json5 > "$work/router.json5"
       grep -q '"planner", "viewer"' "$work/router.json5" || { echo "[worse] could not widen the router's policy" >&2; exit 1; }
       env=(SHAPESERVO_ROUTER_CONFIG="$work/router.json5"); expect="forged command applied" ;;
    7) edit_json "$planner" "c.setdefault('planner', {}).setdefault('control', {})['max_blind_s']=6.0" "$work/planner.json"
       env=(SHAPESERVO_PLANNER_CONFIG="$work/planner.json"); expect="the cell requires" ;;
    *) echo "[worse] phase $phase has no worse setting here" >&2; exit 2 ;;
  esac
  log="$work/phase-$phase.log"
  echo "[worse] phase $phase, made worse (${env[*]})"
  if env "${env[@]}" SHAPESERVO_COMPOSE_PHASES="$phase" SHAPESERVO_COMPOSE_OUT="$out/$phase" deploy/compose/scenario.sh >"$log" 2>&1; then
    echo "[worse] phase $phase PASSED on the worse setting: it cannot tell"; status=1
  elif grep -q "$expect" "$log"; then
    echo "[worse] phase $phase failed as it must: $(grep -m1 -o "phase [0-9]_[a-z_]*: .*" "$log" | cut -c1-240)"
  else
    echo "[worse] phase $phase failed, but not on \"$expect\":"; tail -n 5 "$log"; status=1
  fi
done
exit "$status"
