"""Where a CM3 run's fill error comes from, tick by tick, outside the workspace.

Reads what `dump_servo OBJECT FILL SEED MODELS_DIR OUT.json` writes (one CM3 run: per tick
the fused points and their visibility, the clear view's points, r_k and u_k) and the
babbling `dump_babbling OBJECT DIR` writes, fits the linear J_c on the training babbling
(as `LinearJacobian::fit`) and prints, per occluded servo tick:

- the fill error (hidden points, fused against the clear view), mm;
- the linear J_c's one-step error on the hidden points from the previous tick's clear
  view (what the model gets wrong in one step with a true input), and how far those
  points moved between the two clear views;
- the seen points' distance from the clear view's.

First the range of the gripper position r_k in the babbling and in the run, per axis.
Then the means: the fill error, and for a surface sampled at fixed sites (the sheet's
4 × 8 grid) the seen sites' error next to a hidden site and away from one.

    cargo build --profile test -p shapeservo-experiments --example dump_servo --example dump_babbling
    $CARGO_TARGET_DIR/debug/examples/dump_babbling sheet /tmp/babbling
    $CARGO_TARGET_DIR/debug/examples/dump_servo sheet linear 1 runs/models /tmp/sheet-linear-1.json
    python experiments/analysis/servo_fill.py sheet /tmp/babbling /tmp/sheet-linear-1.json

Needs numpy.
"""

import json
import sys

import numpy as np

from babbling_models import load

SHEET_ROWS, SHEET_COLS = 4, 8


def grid_neighbours(i):
    r, c = divmod(i, SHEET_COLS)
    return [
        rr * SHEET_COLS + cc
        for rr in range(r - 1, r + 2)
        for cc in range(c - 1, c + 2)
        if (rr, cc) != (r, c) and 0 <= rr < SHEET_ROWS and 0 <= cc < SHEET_COLS
    ]


def mm(a, b):
    return np.linalg.norm(a - b, axis=-1).mean() * 1e3


def main():
    obj, babbling, dump = sys.argv[1], sys.argv[2], sys.argv[3]
    c, r, u, c_next = load(f"{babbling}/{obj}-train.json")
    n = c.shape[1]
    jc = np.linalg.lstsq(u, (c_next - c).reshape(len(c), -1), rcond=None)[0]
    ticks = json.load(open(dump))
    servo_r = np.array([t["r"] for t in ticks if t["servo_tick"] is not None])
    for axis, name in enumerate("xyz"):
        print(
            f"r_{name}: babbling {r[:, axis].min():.4f}..{r[:, axis].max():.4f} m, "
            f"servo run {servo_r[:, axis].min():.4f}..{servo_r[:, axis].max():.4f} m"
        )
    fills, next_to_hidden, away = [], [], []
    print("tick hidden  fill  J_c-one-step  moved  seen")
    previous = None
    for t in ticks:
        usable = t["fused"] is not None and t["clear"] is not None
        if t["servo_tick"] is not None and t["occluded"] and usable:
            fused, clear, seen = np.array(t["fused"]), np.array(t["clear"]), np.array(t["visible"])
            hidden = ~seen
            if hidden.any():
                fill = mm(fused[hidden], clear[hidden])
                fills.append(fill)
                row = f"{t['servo_tick']:4d} {hidden.sum():6d} {fill:5.2f}"
                if previous is not None and previous["clear"] is not None:
                    before = np.array(previous["clear"])
                    step = before + (np.array(previous["u"]) @ jc).reshape(n, 3)
                    row += f" {mm(step[hidden], clear[hidden]):13.2f} {mm(before[hidden], clear[hidden]):6.2f}"
                else:
                    row += " " * 21
                if seen.any():
                    row += f" {mm(fused[seen], clear[seen]):5.2f}"
                print(row)
            if n == SHEET_ROWS * SHEET_COLS:
                for i in np.flatnonzero(seen):
                    d = np.linalg.norm(fused[i] - clear[i]) * 1e3
                    (next_to_hidden if any(not seen[j] for j in grid_neighbours(i)) else away).append(d)
        previous = t
    print(f"fill error {np.mean(fills):.2f} mm over {len(fills)} occluded ticks")
    if next_to_hidden and away:
        print(
            f"seen sites next to a hidden one {np.mean(next_to_hidden):.2f} mm from the clear view "
            f"(90th percentile {np.percentile(next_to_hidden, 90):.2f}, {len(next_to_hidden)} sites), "
            f"elsewhere {np.mean(away):.2f} mm ({len(away)})"
        )


if __name__ == "__main__":
    main()
