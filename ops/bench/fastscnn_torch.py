#!/usr/bin/env python3
"""Fast-SCNN with group norm: planloc-model (burn with planloc's CPU kernels) against PyTorch on the CPU.

The same network (1,775,110 parameters, layer for layer as model/src/model.rs), the same inputs
and the same cases as `cargo bench --workspace --bench peer`: a forward pass of three
camera images, and one training step (forward, cross-entropy ignoring label 255, backward,
Adam) at batch 10, at 480x640 and 96x128. PyTorch runs with 2 threads (the machine's cores) and
with 1; the table compares with the faster of the two. Run from the repository root:

    python3 ops/bench/fastscnn_torch.py [--reps 3] [--rounds 3] [--sizes 96x128,480x640] [--no-cargo]

The first run makes a virtualenv under ~/.cache/planloc/torch-venv and installs torch from PyPI
(the CUDA build, about 5 GB with its nvidia-* wheels; the CPU-only index is not reachable here)
and re-runs itself in it. Our figures come from the cargo bench (its JSON lines; a cargo build
of it first). Each round runs planloc, then PyTorch with 2 threads and with 1; the host's speed
drifts by up to 2x over minutes, so the table gives medians over rounds and the ratio's range.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

VENV = Path.home() / ".cache" / "planloc" / "torch-venv"


def ensure_torch():
    try:
        import torch  # noqa: F401
        return
    except ImportError:
        pass
    python = VENV / "bin" / "python"
    if not python.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    probe = subprocess.run([str(python), "-c", "import torch"], capture_output=True)
    if probe.returncode != 0:
        subprocess.run([str(python), "-m", "pip", "install", "--root-user-action=ignore", "torch", "numpy"], check=True)
    os.execv(str(python), [str(python), *sys.argv])


def build_model():
    import torch
    from torch import nn
    import torch.nn.functional as F

    def gn(channels):
        groups = min(32, channels)
        while channels % groups:
            groups -= 1
        return nn.GroupNorm(groups, channels, eps=1e-3)

    class ConvGn(nn.Module):
        def __init__(self, cin, cout, k, stride, relu):
            super().__init__()
            self.conv = nn.Conv2d(cin, cout, k, stride, padding=(k - 1) // 2, bias=True)
            self.norm = gn(cout)
            self.relu = relu

        def forward(self, x):
            x = self.norm(self.conv(x))
            return F.relu(x) if self.relu else x

    class DsConvGn(nn.Module):
        def __init__(self, cin, cout, stride, relu=True):
            super().__init__()
            self.depthwise = nn.Conv2d(cin, cin, 3, stride, padding=1, groups=cin, bias=False)
            self.pointwise = nn.Conv2d(cin, cout, 1, bias=True)
            self.norm = gn(cout)
            self.relu = relu

        def forward(self, x):
            x = self.norm(self.pointwise(self.depthwise(x)))
            return F.relu(x) if self.relu else x

    class Bottleneck(nn.Module):
        def __init__(self, cin, cout, stride, residual):
            super().__init__()
            hidden = cin * 6
            self.expand = ConvGn(cin, hidden, 1, 1, True)
            self.depthwise = nn.Conv2d(hidden, hidden, 3, stride, padding=1, groups=hidden, bias=True)
            self.depthwise_norm = gn(hidden)
            self.project = ConvGn(hidden, cout, 1, 1, False)
            self.residual = residual and cin == cout and stride == 1

        def forward(self, x):
            y = self.expand(x)
            y = F.relu(self.depthwise_norm(self.depthwise(y)))
            y = self.project(y)
            return y + x if self.residual else y

    def up(x, size):
        return x if tuple(x.shape[-2:]) == tuple(size) else F.interpolate(
            x, size=size, mode="bilinear", align_corners=False)

    class FastScnn(nn.Module):
        def __init__(self, classes=2):
            super().__init__()
            self.conv = ConvGn(3, 32, 3, 2, True)
            self.dsconv1 = DsConvGn(32, 64, 2)
            self.dsconv2 = DsConvGn(64, 64, 2)
            blocks, c = [], 64
            for out, stride in [(64, 2), (96, 2), (128, 1)]:
                for r in range(3):
                    blocks.append(Bottleneck(c, out, stride if r == 0 else 1, r > 0))
                    c = out
            self.bottlenecks = nn.Sequential(*blocks)
            self.bins = [2, 4, 6, 8]
            self.pyramid = nn.ModuleList(nn.Conv2d(128, 128, 3, padding=1, bias=True) for _ in self.bins)
            pooled = 128 * 5
            self.high_res = ConvGn(64, 128, 1, 1, False)
            self.low_res_depthwise = nn.Conv2d(pooled, pooled, 3, padding=4, dilation=4, groups=pooled, bias=False)
            self.low_res_pointwise = nn.Conv2d(pooled, 128, 1, bias=True)
            self.low_res_norm = gn(128)
            self.low_res_out = nn.Conv2d(128, 128, 1, bias=True)
            self.norm = gn(128)
            self.cls1 = DsConvGn(128, 128, 1)
            self.cls2 = DsConvGn(128, 128, 1)
            self.out = ConvGn(128, classes, 1, 1, False)

        def forward(self, x):
            h, w = x.shape[-2:]
            high = self.dsconv2(self.dsconv1(self.conv(x)))
            g = self.bottlenecks(high)
            gh, gw = g.shape[-2:]
            parts = [g] + [up(conv(F.adaptive_avg_pool2d(g, b)), (gh, gw)) for conv, b in zip(self.pyramid, self.bins)]
            g = torch.cat(parts, 1)
            low = up(g, high.shape[-2:])
            low = F.relu(self.low_res_norm(self.low_res_pointwise(self.low_res_depthwise(low))))
            low = self.low_res_out(low)
            features = F.relu(self.norm(self.high_res(high) + low))
            scores = self.out(self.cls2(self.cls1(features)))
            return up(scores, (h, w))

    return FastScnn()


def inputs(count, h, w):
    """The bench's frames: RGB (i * 31 + n * 97) % 251 / 255, labels 0 on the top half, 1 below."""
    import torch
    i = torch.arange(h * w * 3, dtype=torch.int64)
    images = torch.stack([((i * 31 + n * 97) % 251).reshape(h, w, 3).permute(2, 0, 1) for n in range(count)])
    labels = (torch.arange(h).reshape(h, 1) * 2 >= h).to(torch.int64).expand(h, w)
    return images.float() / 255.0, labels.unsqueeze(0).expand(count, h, w).contiguous()


def timed(reps, f):
    f()
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        f()
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2] * 1e3, times[0] * 1e3


def torch_cases(sizes, reps, threads):
    import torch
    torch.manual_seed(0)
    torch.set_num_threads(threads)
    rows = []
    for h, w in sizes:
        model = build_model()
        params = sum(p.numel() for p in model.parameters() if p.requires_grad)
        assert params == 1_775_110, params
        images, _ = inputs(3, h, w)
        with torch.inference_mode():
            rows.append(("forward", 3, h, w, *timed(reps, lambda: model(images))))
        images, labels = inputs(10, h, w)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, eps=1e-7)

        def step():
            optimizer.zero_grad(set_to_none=True)
            loss = torch.nn.functional.cross_entropy(model(images), labels, ignore_index=255)
            loss.backward()
            optimizer.step()

        rows.append(("train_step", 10, h, w, *timed(reps, step)))
    return rows


def planloc_cases(sizes, reps):
    """Our cases from `cargo bench --workspace --bench peer` (its JSON lines): {(case, h, w): median ms}."""
    env = dict(os.environ, PLANLOC_BENCH_REPS=str(reps), PLANLOC_BENCH_SIZES=",".join(f"{h}x{w}" for h, w in sizes))
    out = subprocess.run(["cargo", "bench", "--workspace", "--bench", "peer"],
                         env=env, capture_output=True, text=True, check=True).stdout
    ours = {}
    for line in out.splitlines():
        if line.startswith("{"):
            r = json.loads(line)
            ours[(r["case"], r["height"], r["width"])] = r["median_ms"]
    return ours


def median(values):
    values = sorted(values)
    return values[len(values) // 2]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--reps", type=int, default=3, help="timed repetitions per case and round")
    parser.add_argument("--rounds", type=int, default=3,
                        help="rounds of (planloc, PyTorch 2 threads, PyTorch 1 thread); the host's speed drifts, "
                             "so the peers alternate and each cell is the median over rounds")
    parser.add_argument("--sizes", default="96x128,480x640")
    parser.add_argument("--no-cargo", action="store_true", help="PyTorch only")
    args = parser.parse_args()
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    ensure_torch()  # may re-run this script in the virtualenv
    import torch

    rounds = []  # per round: (ours, {threads: rows})
    for r in range(args.rounds):
        ours = {} if args.no_cargo else planloc_cases(sizes, args.reps)
        theirs = {t: torch_cases(sizes, args.reps, t) for t in (2, 1)}
        rounds.append((ours, theirs))
        print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)

    print(f"torch {torch.__version__}; {args.rounds} rounds of {args.reps} reps after a warm-up; "
          "median over rounds of each round's median, ms; ratio = planloc / the faster PyTorch setting "
          "(and its range over rounds)")
    print("| case | size | planloc (2 threads) | PyTorch 2 threads | PyTorch 1 thread | ratio to the faster | range |")
    print("|---|---|---|---|---|---|---|")
    for index, (case, batch, h, w, _, _) in enumerate(rounds[0][1][2]):
        two = [rd[1][2][index][4] for rd in rounds]
        one = [rd[1][1][index][4] for rd in rounds]
        mine = [rd[0][(case, h, w)] for rd in rounds if (case, h, w) in rd[0]]
        best = [min(a, b) for a, b in zip(two, one)]
        if mine:
            per_round = [m / b for m, b in zip(mine, best)]
            ratio = f"{median(mine) / median(best):.2f}x"
            spread = f"{min(per_round):.2f}-{max(per_round):.2f}x"
            mine_s = f"{median(mine):.0f} ms"
        else:
            ratio = spread = mine_s = "-"
        print(f"| {case} (batch {batch}) | {h}x{w} | {mine_s} | {median(two):.0f} ms | {median(one):.0f} ms "
              f"| {ratio} | {spread} |")
        print(json.dumps({"peer": "torch", "case": case, "batch": batch, "height": h, "width": w,
                          "median_ms_2_threads": median(two), "median_ms_1_thread": median(one),
                          "planloc_median_ms": median(mine) if mine else None}))


if __name__ == "__main__":
    main()
