"""PyTorch-eager training throughput of the SPN, for comparison with the crate's
bench (cargo bench -p shapeservo-gpu-predictor --bench train_throughput).

  python bench_train.py [--samples 1000] [--epochs 3] [--device cpu|cuda] [--threads 2]

The same network as src/model.rs (spn.py's SpnNet) and the same discriminator and step
as src/train.rs: per batch of 32, a discriminator step on real against detached predicted
shapes, then a generator step on zeta_mre * L_mre + (1 - zeta_mre) * L_adv, each with
its own Adam (lr 1e-3). Inputs are random tensors of the training inputs' sizes (the
content does not change the work); 80 % of --samples are trained on, as in Rust.
Prints samples per second over the median epoch after the first.
"""

import argparse
import time

import torch
from torch import nn

from spn import SpnNet

DISCRIMINATOR_WIDTHS = [128, 256, 512, 1024]
DISCRIMINATOR_FC_WIDTHS = [512, 256, 64, 1]


class Discriminator(nn.Module):
    """Serial MLP on the shape, max-pool of its last three layers (1792), FC to a logit."""

    def __init__(self):
        super().__init__()
        c_in = 3
        self.convs = nn.ModuleList()
        self.norms = nn.ModuleList()
        for w in DISCRIMINATOR_WIDTHS:
            self.convs.append(nn.Conv1d(c_in, w, 1))
            self.norms.append(nn.BatchNorm1d(w))
            c_in = w
        d_in = sum(DISCRIMINATOR_WIDTHS[1:])
        self.fc = nn.ModuleList()
        for w in DISCRIMINATOR_FC_WIDTHS:
            self.fc.append(nn.Linear(d_in, w))
            d_in = w

    def forward(self, shapes):
        h = shapes.transpose(1, 2)
        pooled = []
        for i, (conv, bn) in enumerate(zip(self.convs, self.norms)):
            h = torch.relu(bn(conv(h)))
            if i >= 1:
                pooled.append(torch.amax(h, dim=2))
        h = torch.cat(pooled, 1)
        for i, layer in enumerate(self.fc):
            h = layer(h)
            if i + 1 < len(self.fc):
                h = torch.relu(h)
        return h


def mre_loss(m, target):
    return torch.sqrt(((m - target) ** 2).sum(dim=(1, 2)) + 1e-12).mean()


def epoch(net, disc, opt_g, opt_d, data, batch, zeta_mre, device):
    high, mid, low, t_high, target = data
    n = high.shape[0]
    perm = torch.randperm(n, device=device)
    bce = nn.BCEWithLogitsLoss()
    start = 0
    while start < n:
        length = min(batch, n - start)
        if length < 2:
            break
        idx = perm[start:start + length]
        start += length
        m = net(high[idx], mid[idx], low[idx])
        loss = mre_loss(m, target[idx])
        if zeta_mre < 1.0:
            ones = torch.ones(length, 1, device=device)
            zeros = torch.zeros(length, 1, device=device)
            real = t_high[idx] + target[idx]
            fake = t_high[idx] + m
            l_d = bce(disc(real), ones) + bce(disc(fake.detach()), zeros)
            opt_d.zero_grad()
            l_d.backward()
            opt_d.step()
            loss = loss * zeta_mre + bce(disc(fake), ones) * (1.0 - zeta_mre)
        opt_g.zero_grad()
        loss.backward()
        opt_g.step()
    if device.type == "cuda":
        torch.cuda.synchronize()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--n", type=int, default=64)
    p.add_argument("--delta", type=int, default=2)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=0, help="intra-op threads (0: PyTorch's default)")
    args = p.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(1)
    n_train = args.samples - round(args.samples * 0.2)
    n, d = args.n, args.delta
    data = (
        torch.randn(n_train, 9, n, device=device),
        torch.randn(n_train, 9, n // d, device=device),
        torch.randn(n_train, 9, n // (d * d), device=device),
        torch.randn(n_train, n, 3, device=device),
        torch.randn(n_train, n, 3, device=device),
    )
    print(f"pytorch {torch.__version__} eager training, device {device}, {torch.get_num_threads()} intra-op threads, "
          f"N = {n}, {args.samples} transitions ({n_train} trained on), batch {args.batch}")
    print("| network | zeta_mre | epochs timed | samples/s (median epoch) | s per epoch |")
    print("|---|---|---|---|---|")
    for zeta_mre in (0.95, 1.0):
        net = SpnNet(n).to(device).train()
        disc = Discriminator().to(device).train()
        opt_g = torch.optim.Adam(net.parameters(), lr=1e-3)
        opt_d = torch.optim.Adam(disc.parameters(), lr=1e-3)
        times = []
        for _ in range(max(2, args.epochs)):
            t0 = time.perf_counter()
            epoch(net, disc, opt_g, opt_d, data, args.batch, zeta_mre, device)
            times.append(time.perf_counter() - t0)
        timed = sorted(times[1:])
        median = timed[len(timed) // 2]
        trained = n_train - (1 if n_train % args.batch == 1 else 0)
        print(f"| paper | {zeta_mre} | {len(timed)} | {trained / median:.0f} | {median:.2f} |")


if __name__ == "__main__":
    main()
