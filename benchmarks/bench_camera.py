"""Throughput of the curbkit.camera models against OpenCV, on the same points in one process.

    python benchmarks/bench_camera.py [--n 1000000] [--repeat 5]

Kannala-Brandt: ``project`` against ``cv2.fisheye.projectPoints`` (rvec = tvec = 0) and ``unproject``
against ``cv2.fisheye.undistortPoints`` (its default criteria: 10 iterations), best of ``--repeat``.
Points are directions up to 89 degrees off axis (where OpenCV's ``atan(r / z)`` is right) at
0.5-80 m; pixels are uniform over the image.  ``ratio`` is curbkit's throughput over OpenCV's.

Then every lens of the built-in rig (``curbkit.io.rig.CAMERA_PRESETS``) on its own valid pixels and
their rays: ``pinhole-radtan`` against ``cv2.projectPoints`` / ``cv2.undistortPoints`` (5
fixed-point iterations by default), the others (no OpenCV model) against the Kannala-Brandt
model's throughput on the same number of points.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

try:
    from curbkit.camera import KannalaBrandt
except ImportError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from curbkit.camera import KannalaBrandt
from curbkit.io.rig import CAMERA_PRESETS, camera_preset

CAMERA = KannalaBrandt(310.0, 310.0, 511.5, 319.5, (0.05, -0.01, 0.002, -0.0005), 1024, 640, 190.0)


def _best(fn, repeat: int) -> float:
    fn()  # warm up (allocations, OpenCV dispatch)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="points per call")
    parser.add_argument("--repeat", type=int, default=5, help="timed calls per function (best is kept)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    cam, n = CAMERA, args.n
    rng = np.random.default_rng(args.seed)

    theta = np.arccos(rng.uniform(np.cos(np.radians(89.0)), 1.0, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    points = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    points *= rng.uniform(0.5, 80.0, (n, 1))
    points_cv = points.reshape(-1, 1, 3)
    pixels = rng.uniform((-0.5, -0.5), (cam.width - 0.5, cam.height - 0.5), (n, 2))
    pixels_cv = pixels.reshape(-1, 1, 2)
    K, D, zero = cam.K, cam.D, np.zeros(3)

    uv, _ = cam.project(points, check_bounds=False)
    uv_cv, _ = cv2.fisheye.projectPoints(points_cv, zero, zero, K, D)
    figures = {"n": n, "repeat": args.repeat, "max_project_diff_px": float(np.abs(uv - uv_cv.reshape(-1, 2)).max())}
    timings = {
        "project": (
            _best(lambda: cam.project(points), args.repeat),
            _best(lambda: cv2.fisheye.projectPoints(points_cv, zero, zero, K, D), args.repeat),
        ),
        "unproject": (
            _best(lambda: cam.unproject(pixels), args.repeat),
            _best(lambda: cv2.fisheye.undistortPoints(pixels_cv, K, D), args.repeat),
        ),
    }
    print(f"{n:,} points, best of {args.repeat}; ratio = curbkit / OpenCV throughput")
    print(f"{'operation':<10} {'curbkit pts/s':>15} {'OpenCV pts/s':>15} {'ratio':>7}   (OpenCV function)")
    names = {"project": "fisheye.projectPoints", "unproject": "fisheye.undistortPoints"}
    for op, (t_ours, t_cv) in timings.items():
        ours, theirs = n / t_ours, n / t_cv
        figures[op] = {
            "curbkit_pts_per_s": ours,
            "opencv_pts_per_s": theirs,
            "ratio": ours / theirs,
            "curbkit_s": t_ours,
            "opencv_s": t_cv,
        }
        print(f"{op:<10} {ours:>15,.0f} {theirs:>15,.0f} {ours / theirs:>7.2f}   ({names[op]})")
    print(f"max |project - projectPoints| = {figures['max_project_diff_px']:.2e} px")
    figures["models"] = _models(n, args.repeat, rng)
    return figures


def _models(n: int, repeat: int, rng) -> dict:
    """Each preset lens on its own valid pixels and rays (see the module docstring)."""
    print(f"\n{'model':<15} {'project pts/s':>14} {'unproject pts/s':>16}  reference (ratio project, unproject)")
    out = {}
    for name in CAMERA_PRESETS:
        model = camera_preset(name)
        rays, ok = model.pixel_rays()
        v, u = np.nonzero(ok)
        pick = rng.integers(0, len(u), n)
        pixels = np.stack([u[pick], v[pick]], 1) + rng.uniform(-0.5, 0.5, (n, 2))
        points = rays[v[pick], u[pick]] * rng.uniform(0.5, 80.0, (n, 1))
        t_p = _best(lambda: model.project(points), repeat)
        t_u = _best(lambda: model.unproject(pixels), repeat)
        if name == "pinhole-radtan":
            zero = np.zeros(3)
            ref = "cv2.projectPoints / cv2.undistortPoints"
            r_p = _best(lambda: cv2.projectPoints(points.reshape(-1, 1, 3), zero, zero, model.K, model.D), repeat)
            r_u = _best(lambda: cv2.undistortPoints(pixels.reshape(-1, 1, 2), model.K, model.D), repeat)
        else:
            ref = "Kannala-Brandt (curbkit)"
            kb = camera_preset("pinhole-equi")
            r_p = _best(lambda: kb.project(points), repeat)
            r_u = _best(lambda: kb.unproject(pixels), repeat)
        out[name] = {
            "project_pts_per_s": n / t_p,
            "unproject_pts_per_s": n / t_u,
            "reference": ref,
            "project_ratio": r_p / t_p,
            "unproject_ratio": r_u / t_u,
        }
        print(f"{name:<15} {n / t_p:>14,.0f} {n / t_u:>16,.0f}  {ref} ({r_p / t_p:.2f}, {r_u / t_u:.2f})")
    return out


if __name__ == "__main__":
    main()
