"""Least-squares one-step models on the camera edge's babbling, outside the workspace.

Reads what `dump_babbling OBJECT DIR` writes (the experiments' training babbling, seed 7,
and the held-out run the report's rollouts are scored on, seed 99) and scores, by
open-loop rollouts of 1, 5, 10 and 20 steps from every fifth start, against the camera's
own points:

- "no change" and the linear J_c (Δc = J_c u, as `LinearJacobian::fit`);
- the affine model of gpu-predictor's affine base (Δc = J_c u + A (z − z̄) + b with
  z = (c̄_k, r_k)) for ridges ρ from 1e-4 to 1e-1 of the state's spread
  (`AFFINE_RIDGE` is 1e-3);
- the affine model without r_k, and the linear J_c in r_k and u_k without c̄_k;
- the linear J_c fitted on 80 % of the training runs (runs of 100 transitions, four random
  draws), as a linear-base SPN's is on its training split, and how far it is from J_c;
- where the linear J_c's one-step error lies, over every held-out transition: the five
  points with the largest mean error, their share of the total, and the median point's.

    cargo build --profile test -p shapeservo-experiments --example dump_babbling
    $CARGO_TARGET_DIR/debug/examples/dump_babbling cable /tmp/babbling
    python experiments/analysis/babbling_models.py cable /tmp/babbling

Needs numpy.
"""

import json
import sys

import numpy as np


def load(path):
    samples = json.load(open(path))
    c = np.array([s["input"]["c_k"] for s in samples])
    r = np.array([s["input"]["r_k"] for s in samples])
    u = np.array([s["input"]["u_k"] for s in samples])
    c_next = np.array([s["c_next"] for s in samples])
    return c, r, u, c_next


def mean_point_error(a, b):
    return np.linalg.norm(a - b, axis=-1).mean()


def rollout_starts(c, c_next, h, stride=5):
    """Starts of h consecutive transitions (each one's c_k the previous one's c_next)."""
    joined = [np.allclose(c_next[i], c[i + 1]) for i in range(len(c) - 1)]
    return [s for s in range(0, len(c) - h + 1, stride) if all(joined[s : s + h - 1])]


def main():
    obj, directory = sys.argv[1], sys.argv[2]
    c, r, u, c_next = load(f"{directory}/{obj}-train.json")
    hc, hr, hu, hc_next = load(f"{directory}/{obj}-held.json")
    n = c.shape[1]
    x = c.reshape(len(c), -1)
    y = (c_next - c).reshape(len(c), -1)

    def rollout(step, h):
        errors = []
        for s in rollout_starts(hc, hc_next, h):
            shape = hc[s]
            for k in range(h):
                shape = step(shape, hr[s + k], hu[s + k])
            errors.append(mean_point_error(shape, hc_next[s + h - 1]))
        return np.mean(errors)

    jc = np.linalg.lstsq(u, y, rcond=None)[0]

    def linear(shape, _r, uk):
        return shape + (uk @ jc).reshape(n, 3)

    def affine(rho, use_c=True, use_r=True):
        x_mean, r_mean = x.mean(0), r.mean(0)
        state = ([r - r_mean] if use_r else []) + ([x - x_mean] if use_c else [])
        f = np.hstack([u] + state + [np.ones((len(x), 1))])
        gram = f.T @ f
        spread = np.mean(np.diag(gram)[3:-1]) if f.shape[1] > 4 else 0.0
        ridge = rho * spread * np.eye(f.shape[1])
        ridge[:3, :3] = 0.0
        ridge[-1, -1] = 0.0
        w = np.linalg.solve(gram + ridge, f.T @ y)

        def step(shape, rk, uk):
            z = ([rk - r_mean] if use_r else []) + ([shape.reshape(-1) - x_mean] if use_c else [])
            return shape + (np.concatenate([uk] + z + [[1.0]]) @ w).reshape(n, 3)

        return step

    rows = [("no change", lambda shape, _r, _u: shape), ("linear J_c", linear)]
    rows += [(f"affine, rho {rho:g}", affine(rho)) for rho in (1e-4, 1e-3, 1e-2, 3e-2, 1e-1)]
    rows += [("affine without r_k, rho 0.001", affine(1e-3, use_r=False))]
    rows += [("J_c and r_k, no c_k", affine(1e-3, use_c=False))]
    runs = np.arange(len(c)) // 100
    draws = np.random.default_rng(1)
    for draw in range(4):
        held_runs = draws.choice(runs.max() + 1, size=(runs.max() + 1) // 5, replace=False)
        kept = ~np.isin(runs, held_runs)
        j80 = np.linalg.lstsq(u[kept], y[kept], rcond=None)[0]
        gap = np.linalg.norm(j80 - jc) / np.linalg.norm(jc)
        rows.append((f"J_c on 80 % (draw {draw}, {gap:.1%} from J_c)", lambda shape, _r, uk, j=j80: shape + (uk @ j).reshape(n, 3)))
    print(f"{obj}: {len(c)} training, {len(hc)} held-out transitions, N = {n}; mm per point")
    print("| model | h = 1 | h = 5 | h = 10 | h = 20 |\n|---|---|---|---|---|")
    for name, step in rows:
        print(f"| {name} | " + " | ".join(f"{rollout(step, h) * 1e3:.3f}" for h in (1, 5, 10, 20)) + " |")
    per_point = np.linalg.norm(hc + (hu @ jc).reshape(len(hc), n, 3) - hc_next, axis=-1).mean(0)
    worst = np.argsort(-per_point)[:5]
    print(
        f"linear J_c, one step, every held-out transition: {per_point.mean() * 1e3:.3f} mm per point; "
        + "worst points "
        + ", ".join(f"{i} ({per_point[i] * 1e3:.3f})" for i in worst)
        + f", {per_point[worst].sum() / per_point.sum():.0%} of the total; median point {np.median(per_point) * 1e3:.3f} mm"
    )


if __name__ == "__main__":
    main()
