"""Open3D's point-to-plane ICP on the scan and plan that `cargo bench -p planloc-edge --bench icp`
writes (plan.ply, scan.xyz, poses.json), for the side-by-side figure in BENCHMARKS.md.

Open3D registers point clouds, so the plan is sampled into a dense cloud with normals (the
approach of the paper's own code); planloc projects onto the triangles themselves.

Usage: python3 ops/bench/icp_open3d.py CASE_DIR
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

times, result = [], None
for _ in range(10):
    seconds, result = run()
    times.append(seconds * 1e3)
error = np.linalg.inv(truth) @ result.transformation
angle = np.degrees(np.arccos(np.clip((np.trace(error[:3, :3]) - 1) / 2, -1, 1)))
print(json.dumps({
    "open3d_version": o3d.__version__,
    "scan_points": len(scan.points),
    "median_ms": statistics.median(times),
    "error_mm": float(np.linalg.norm(error[:3, 3]) * 1e3),
    "error_deg": float(angle),
    "fitness": result.fitness,
}, indent=2))
