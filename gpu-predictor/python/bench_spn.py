"""PyTorch-eager latency of the SPN encoder on this machine, for comparison with
the crate's criterion bench (cargo bench -p shapeservo-gpu-predictor).

  python bench_spn.py [--n 64] [--device cpu|cuda] [--iters 500]

Same network and input sizes as the Rust bench (random weights, eval mode,
no_grad, inputs already preprocessed), p50/p99 per forward pass in ms.
"""

import argparse
import time

import torch

from spn import SpnNet


def measure(net, batch, n, delta, device, iters):
    high = torch.randn(batch, 9, n, device=device)
    mid = torch.randn(batch, 9, n // delta, device=device)
    low = torch.randn(batch, 9, n // (delta * delta), device=device)
    times = []
    with torch.no_grad():
        for _ in range(20):
            net(high, mid, low)
        for _ in range(iters):
            t0 = time.perf_counter()
            net(high, mid, low)
            if device.type == "cuda":
                torch.cuda.synchronize()
            times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    return times[len(times) // 2], times[min(len(times) - 1, int(len(times) * 0.99))]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=64)
    p.add_argument("--delta", type=int, default=2)
    p.add_argument("--device", default="cpu")
    p.add_argument("--iters", type=int, default=500)
    args = p.parse_args()
    device = torch.device(args.device)
    torch.manual_seed(0)
    net = SpnNet(args.n).to(device).eval()
    print(f"pytorch {torch.__version__} eager, device {device}, threads {torch.get_num_threads()}, N={args.n}")
    print("| batch | p50 (ms) | p99 (ms) |")
    print("|---|---|---|")
    for batch in (1, 16):
        p50, p99 = measure(net, batch, args.n, args.delta, device, args.iters)
        print(f"| {batch} | {p50:.3f} | {p99:.3f} |")


if __name__ == "__main__":
    main()
