#!/usr/bin/env python3
"""SLIC superpixels: planloc-edge's `slic` against scikit-image's `slic`, speed and quality.

Runs both with the paper's parameters (400 superpixels, compactness 10, sigma 0.2) on the five
real 640x480 frames of data/real-rgbd and on a synthetic image of flat regions, and
prints one table. Run from the repository root:

    pip install scikit-image
    python3 ops/bench/slic_skimage.py [--runs 5] [--ours-runs 20]

Our labels and time come from `cargo run --release --example slic_labels --
IN.png OUT.u32 --runs N` (one little-endian u32 a pixel; the example prints the median of N
in-process runs after a warm-up). skimage's time is the median of --runs calls of
`skimage.segmentation.slic(img, n_segments=400, compactness=10, sigma=0.2, start_label=0)`.

Quality needs ground truth. The real frames have none, so their depth stands in for it:
- boundary ground truth: pixels where depth jumps, i.e. a 4-neighbour (right or below) with
  valid depth differing by more than 5% of the nearer depth (|d1 - d2| > 0.05 min(d1, d2));
- region ground truth (for the undersegmentation error): the 4-connected regions of valid depth
  pixels that are not boundary pixels; the boundary pixels, pixels without depth and regions
  under 64 pixels are left out.
Depth and colour of these frames are not perfectly registered and depth misses many edges a
camera sees, so the absolute figures are low for any method; what counts is ours against skimage
on the same truth. The synthetic image (four flat rectangles and a disc, noise 8 levels, 640x480)
has exact ground truth.

Metrics (the same definitions as planloc_edge::slic::metrics):
- BR: boundary recall at 2 px, the share of ground-truth boundary pixels with a superpixel
  boundary pixel within a 5x5 square (a boundary pixel: its right or lower neighbour differs);
- UE: undersegmentation error, Neubert and Protzel's corrected form,
  1/N * sum over segments G, over superpixels S meeting G, of min(|S & G|, |S - G|);
- agree: share of pixels on which ours and skimage's partitions agree, i.e. the achievable
  segmentation accuracy of our superpixels with skimage's as ground truth.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy import ndimage
from skimage.io import imread, imsave
from skimage.segmentation import slic

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DATA = os.path.join(REPO, "data", "real-rgbd")
PARAMS = dict(n_segments=400, compactness=10, sigma=0.2, start_label=0)


def read_pgm16(path):
    """A binary 16-bit PGM (P5, big-endian) as uint16."""
    with open(path, "rb") as f:
        data = f.read()
    fields, pos = [], 0
    while len(fields) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            while data[pos : pos + 1] not in (b"\n", b""):
                pos += 1
            continue
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        fields.append(data[pos:end])
        pos = end
    magic, width, height, maxval = fields[0], int(fields[1]), int(fields[2]), int(fields[3])
    assert magic == b"P5" and maxval > 255, f"{path}: not a 16-bit binary PGM"
    return np.frombuffer(data[pos + 1 : pos + 1 + 2 * width * height], dtype=">u2").reshape(height, width)


def boundaries(labels):
    """Boundary pixels: the right or lower neighbour has another label."""
    b = np.zeros(labels.shape, bool)
    b[:, :-1] |= labels[:, :-1] != labels[:, 1:]
    b[:-1, :] |= labels[:-1, :] != labels[1:, :]
    return b


def dilate(mask, r):
    """True within Chebyshev distance r of a true pixel."""
    out = mask.copy()
    for axis in (0, 1):
        grown = out.copy()
        for s in range(1, r + 1):
            grown |= np.roll(out, s, axis) & _shift_ok(out.shape, s, axis)
            grown |= np.roll(out, -s, axis) & _shift_ok(out.shape, -s, axis)
        out = grown
    return out


def _shift_ok(shape, s, axis):
    ok = np.ones(shape, bool)
    idx = [slice(None)] * 2
    idx[axis] = slice(0, s) if s > 0 else slice(shape[axis] + s, shape[axis])
    ok[tuple(idx)] = False
    return ok


def boundary_recall(labels, gt_boundary, tolerance=2):
    total = gt_boundary.sum()
    return float((gt_boundary & dilate(boundaries(labels), tolerance)).sum() / total) if total else 1.0


def undersegmentation_error(labels, gt, valid):
    """Neubert-Protzel UE over the valid pixels."""
    s, g = labels[valid].astype(np.int64), gt[valid].astype(np.int64)
    pair = s * (g.max() + 1) + g
    keys, overlap = np.unique(pair, return_counts=True)
    sp = keys // (g.max() + 1)
    size = np.bincount(s)[sp]
    return float(np.minimum(overlap, size - overlap).sum() / len(s))


def agreement(ours, theirs):
    """Achievable segmentation accuracy of `ours` against `theirs` as ground truth."""
    pair = ours.astype(np.int64).ravel() * (theirs.max() + 1) + theirs.ravel()
    keys, overlap = np.unique(pair, return_counts=True)
    best = np.zeros(ours.max() + 1, np.int64)
    np.maximum.at(best, keys // (theirs.max() + 1), overlap)
    return float(best.sum() / ours.size)


def depth_truth(depth_mm):
    """Boundary and region ground truth from depth jumps of more than 5%."""
    d = depth_mm.astype(np.float64)
    valid = d > 0
    jump_r = valid[:, :-1] & valid[:, 1:] & (np.abs(d[:, :-1] - d[:, 1:]) > 0.05 * np.minimum(d[:, :-1], d[:, 1:]))
    jump_d = valid[:-1, :] & valid[1:, :] & (np.abs(d[:-1, :] - d[1:, :]) > 0.05 * np.minimum(d[:-1, :], d[1:, :]))
    boundary = np.zeros(d.shape, bool)
    boundary[:, :-1] |= jump_r
    boundary[:-1, :] |= jump_d
    # Regions: 4-connected valid pixels, cut along the jump pixels (which are left out).
    region, _ = ndimage.label(valid & ~boundary)
    sizes = np.bincount(region.ravel())
    keep = (region > 0) & (sizes[region] >= 64)
    return boundary, region, keep


def synthetic(width=640, height=480, noise=8.0, seed=1):
    """Four flat rectangles meeting off the seed grid and a disc across three of them."""
    colours = np.array([[200, 40, 40], [40, 160, 60], [50, 60, 200], [230, 210, 60], [120, 30, 140]], float)
    y, x = np.mgrid[:height, :width]
    region = (x >= width * 9 // 20).astype(int) + 2 * (y >= height * 11 // 25)
    region[(x - width * 0.6) ** 2 + (y - height * 0.55) ** 2 <= (height * 0.22) ** 2] = 4
    rng = np.random.default_rng(seed)
    img = np.clip(np.round(colours[region] + noise * rng.standard_normal(region.shape + (3,))), 0, 255)
    return img.astype(np.uint8), region


def ours(png, out, runs):
    cmd = ["cargo", "run", "--release", "-q", "--example", "slic_labels", "--", png, out, "--runs", str(runs)]
    result = subprocess.run(cmd, cwd=REPO, check=True, capture_output=True, text=True)
    info = json.loads(result.stdout.strip().splitlines()[-1])
    labels = np.fromfile(out, dtype="<u4").reshape(info["height"], info["width"])
    return labels, info["median_ms"]


def theirs(img, runs):
    times, labels = [], None
    for _ in range(runs):
        start = time.perf_counter()
        labels = slic(img, **PARAMS)
        times.append((time.perf_counter() - start) * 1e3)
    return labels, float(np.median(times))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=5, help="skimage runs per image (median)")
    parser.add_argument("--ours-runs", type=int, default=20, help="our runs per image (median)")
    args = parser.parse_args()

    cases = []
    for i in range(1, 6):
        colour, depth = os.path.join(DATA, "color", f"{i}.png"), os.path.join(DATA, "depth", f"{i}.pgm")
        if not os.path.exists(colour):
            print(f"skipping frame {i}: {colour} not found", file=sys.stderr)
            continue
        boundary, region, keep = depth_truth(read_pgm16(depth))
        cases.append((f"real {i}.png", imread(colour)[..., :3], colour, boundary, region, keep))
    img, region = synthetic()
    with tempfile.TemporaryDirectory() as tmp:
        synth_png = os.path.join(tmp, "synthetic.png")
        imsave(synth_png, img, check_contrast=False)
        cases.append(("synthetic", img, synth_png, boundaries(region), region, np.ones(region.shape, bool)))

        print(f"load average before: {os.getloadavg()[0]:.2f}, {os.cpu_count()} CPUs")
        header = "| image | ours ms | skimage ms | speed-up | BR ours | BR skimage | UE ours | UE skimage | count ours | count skimage | agree |"
        print(header)
        print("|" + "---|" * (header.count("|") - 1))
        totals = []
        for name, image, png, gt_boundary, gt_region, keep in cases:
            our_labels, our_ms = ours(png, os.path.join(tmp, "labels.u32"), args.ours_runs)
            sk_labels, sk_ms = theirs(image, args.runs)
            row = (
                our_ms,
                sk_ms,
                sk_ms / our_ms,
                boundary_recall(our_labels, gt_boundary),
                boundary_recall(sk_labels, gt_boundary),
                undersegmentation_error(our_labels, gt_region, keep),
                undersegmentation_error(sk_labels, gt_region, keep),
                int(our_labels.max()) + 1,
                int(sk_labels.max()) + 1,
                agreement(our_labels, sk_labels),
            )
            if name.startswith("real"):
                totals.append(row)
            print_row(name, row)
        if totals:
            print_row(f"real, median of {len(totals)}", [float(np.median(column)) for column in zip(*totals)])
        print(f"load average after: {os.getloadavg()[0]:.2f}")


def print_row(name, row):
    print(
        f"| {name} | {row[0]:.1f} | {row[1]:.0f} | {row[2]:.0f}x | {row[3]:.3f} | {row[4]:.3f} | "
        f"{row[5]:.3f} | {row[6]:.3f} | {row[7]:.0f} | {row[8]:.0f} | {100 * row[9]:.2f}% |"
    )


if __name__ == "__main__":
    main()
