"""The SPN encoder of shapeservo-gpu-predictor, in PyTorch.

Defines the same network as src/model.rs (parameter names match), reads the
crate's model package (JSON metadata + safetensors-layout weights + SHA-256),
runs forward passes and exports TorchScript that tch::CModule can load.

  python spn.py forward  PACKAGE INPUTS.npz OUTPUT.npz   # inputs: high, mid, low
  python spn.py export   PACKAGE MODEL.pt
  python spn.py info     PACKAGE

The network maps the three B x 9 x L inputs (T, Lambda, Sigma at N, N/delta,
N/delta^2 points) to M (B x N x 3); de-normalisation and the residual add (to c_k,
or to c_k + J_c u_k for a package with "base": "linear" and its "linear_jacobian")
are done by the caller, as in Rust (see the package's "normalisation").
"""

import argparse
import hashlib
import json
import struct
import sys

import numpy as np
import torch
from torch import nn

MAGIC = b"SSSPN\x00\x00\x01"
CMLP_WIDTHS = [64, 128, 256, 512, 1024]
CMLP_FEATURE_DIM = 1920
INPUT_CHANNELS = 9


class PointMlp(nn.Module):
    """Five 1x1 convolutions with batch norm and ReLU; max-pools layers 1-4 and concatenates."""

    def __init__(self, in_channels, widths):
        super().__init__()
        if len(widths) != 5:
            raise ValueError("the CMLP has five layers")
        c_in = in_channels
        for i, w in enumerate(widths):
            setattr(self, f"conv{i}", nn.Conv1d(c_in, w, 1))
            setattr(self, f"bn{i}", nn.BatchNorm1d(w))
            c_in = w

    def forward(self, x):
        # Unrolled so that TorchScript can compile it and the parameter names
        # stay conv{i}/bn{i}, as in src/model.rs.
        x = torch.relu(self.bn0(self.conv0(x)))
        x1 = torch.relu(self.bn1(self.conv1(x)))
        x2 = torch.relu(self.bn2(self.conv2(x1)))
        x3 = torch.relu(self.bn3(self.conv3(x2)))
        x4 = torch.relu(self.bn4(self.conv4(x3)))
        return torch.cat([torch.amax(x1, dim=2), torch.amax(x2, dim=2), torch.amax(x3, dim=2), torch.amax(x4, dim=2)], 1)


class SpnNet(nn.Module):
    """Three CMLPs, V = [v1, v2, v3] (B x 1920 x 3), then the head to M (B x N x 3): the
    paper's 1-D convolution ("per-column"), or one linear layer from all of V ("mixed")."""

    def __init__(self, n_points, head="per-column"):
        super().__init__()
        self.high = PointMlp(INPUT_CHANNELS, CMLP_WIDTHS)
        self.mid = PointMlp(INPUT_CHANNELS, CMLP_WIDTHS)
        self.low = PointMlp(INPUT_CHANNELS, CMLP_WIDTHS)
        self.n_points = n_points
        self.mixed = head == "mixed"
        if self.mixed:
            self.head = nn.Linear(3 * CMLP_FEATURE_DIM, 3 * n_points)
        elif head == "per-column":
            self.head = nn.Conv1d(CMLP_FEATURE_DIM, n_points, 1)
        else:
            raise ValueError(f"unknown head {head!r}")

    def forward(self, high, mid, low):
        v = torch.stack([self.high(high), self.mid(mid), self.low(low)], 2)
        if self.mixed:
            return self.head(torch.flatten(v, 1)).view(-1, self.n_points, 3)
        return self.head(v)


def _block(body, cursor):
    (length,) = struct.unpack_from("<Q", body, cursor)
    start = cursor + 8
    end = start + length
    if end > len(body):
        raise ValueError("truncated package block")
    return body[start:end], end


def read_package(path):
    """Returns (metadata dict, {name: float32 array}); raises on a bad checksum."""
    data = open(path, "rb").read()
    body, recorded = data[:-32], data[-32:]
    if hashlib.sha256(body).digest() != recorded:
        raise ValueError("package checksum mismatch")
    if body[:8] != MAGIC:
        raise ValueError("bad magic")
    meta, cursor = _block(body, 8)
    weights, cursor = _block(body, cursor)
    if cursor != len(body):
        raise ValueError("trailing bytes")
    header_bytes, offset = _block(weights, 0)
    header = json.loads(header_bytes)
    tensors = {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        if entry["dtype"] != "F32":
            raise ValueError(f"{name}: dtype {entry['dtype']}")
        a, b = entry["data_offsets"]
        arr = np.frombuffer(weights[offset + a: offset + b], dtype="<f4").reshape(entry["shape"])
        tensors[name] = arr.copy()
    return json.loads(meta), tensors


def load_net(path):
    meta, tensors = read_package(path)
    net = SpnNet(meta["config"]["n_points"], meta["config"].get("head", "per-column"))
    state = {k: torch.from_numpy(v) for k, v in tensors.items()}
    missing, unexpected = net.load_state_dict(state, strict=False)
    # tch keeps no num_batches_tracked counter; it only matters for momentum=None.
    missing = [m for m in missing if not m.endswith("num_batches_tracked")]
    if missing or unexpected:
        raise ValueError(f"weights do not fit the network: missing {missing}, unexpected {unexpected}")
    net.eval()
    return meta, net


def main(argv):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("forward")
    f.add_argument("package")
    f.add_argument("inputs")
    f.add_argument("output")
    e = sub.add_parser("export")
    e.add_argument("package")
    e.add_argument("output")
    i = sub.add_parser("info")
    i.add_argument("package")
    args = parser.parse_args(argv)

    meta, net = load_net(args.package)
    if args.cmd == "forward":
        inputs = np.load(args.inputs)
        with torch.no_grad():
            m = net(*(torch.from_numpy(inputs[k].astype(np.float32)) for k in ("high", "mid", "low")))
        np.savez(args.output, m=m.numpy())
    elif args.cmd == "export":
        scripted = torch.jit.script(net)
        scripted.save(args.output)
    else:
        print(json.dumps({"config": meta["config"], "training": meta["training"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
