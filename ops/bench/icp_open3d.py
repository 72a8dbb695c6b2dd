"""Open3D's point-to-plane ICP on the scan and plan that `cargo bench -p planloc-edge --bench icp`
writes (plan.ply, scan.xyz, poses.json), for the side-by-side figure in BENCHMARKS.md.

Open3D registers point clouds, so the plan is sampled into a dense cloud with normals (the
approach of the paper's own code); planloc projects onto the triangles themselves.
`registration_icp` builds a k-d tree of the map inside every call; planloc builds its plan
index once per building. `map_tree_ms` times that tree alone, and `median_ms_without_map_tree`
is the call less it, the fairer figure next to planloc's per-scan time.

Usage: python3 ops/bench/icp_open3d.py CASE_DIR [RUNS]
"""
import json
import statistics
import sys
import time

import numpy as np
import open3d as o3d

case = sys.argv[1]
poses = json.load(open(f"{case}/poses.json"))
truth, start = np.array(poses["truth"]), np.array(poses["start"])
mesh = o3d.io.read_triangle_mesh(f"{case}/plan.ply")
mesh.compute_triangle_normals()
plan = mesh.sample_points_uniformly(number_of_points=400_000, use_triangle_normal=True)
scan = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.loadtxt(f"{case}/scan.xyz")))
o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

def run():
    scan_copy = o3d.geometry.PointCloud(scan)
    begin = time.perf_counter()
    scan_copy = scan_copy.voxel_down_sample(0.1 / 10 ** (1 / 3))  # ~10 points per (10 cm)^3, as planloc
    result = o3d.pipelines.registration.registration_icp(
        scan_copy, plan, 2.0, start,
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=40),
    )
    return time.perf_counter() - begin, result

runs = int(sys.argv[2]) if len(sys.argv) > 2 else 10
times, result = [], None
for _ in range(runs):
    seconds, result = run()
    times.append(seconds * 1e3)
tree_times = []
for _ in range(runs):
    begin = time.perf_counter()
    o3d.geometry.KDTreeFlann(plan)
    tree_times.append((time.perf_counter() - begin) * 1e3)
error = np.linalg.inv(truth) @ result.transformation
angle = np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1)))
print(json.dumps({
    "open3d_version": o3d.__version__,
    "scan_points": len(scan.points),
    "runs": runs,
    "median_ms": statistics.median(times),
    "map_tree_ms": statistics.median(tree_times),
    "median_ms_without_map_tree": statistics.median(times) - statistics.median(tree_times),
    "error_mm": float(np.linalg.norm(error[:3, 3]) * 1e3),
    "error_deg": float(angle),
    "fitness": result.fitness,
}, indent=2))
