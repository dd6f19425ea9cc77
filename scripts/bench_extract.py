"""Benchmark everything after the video: frame-0 detection, tracking, 2D kinematics, lift and the GLB
export (previews excluded), on 81-frame 832x480 reference videos of the shared assets.

    python scripts/bench_extract.py [--frames 81] [--repeats 3] [--tracker color]

Target (issue 3): at most 1.5 s median for 81 frames and up to 64 joints on this 2-core machine.
The CPU column is the process's CPU time (all threads): on a shared, loaded machine the wall-clock
total mostly measures the other jobs; the load average is printed with the table.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from animaspark.config import CameraConfig, ExportConfig, ModelConfig, RenderConfig  # noqa: E402
from animaspark.export import export_glb  # noqa: E402
from animaspark.kinematics import KinematicsConfig  # noqa: E402
from animaspark.lift import LiftConfig  # noqa: E402
from animaspark.paths import shared_assets_dir  # noqa: E402
from animaspark.pipeline import RunConfig, extract_motion, prepare_conditioning  # noqa: E402
from animaspark.rig import load_rig  # noqa: E402
from animaspark.track import TrackerConfig  # noqa: E402
from animaspark.video import VideoConfig, render_reference  # noqa: E402

CASES = ["fox_quaternius:Gallop:side:deform", "husky_draco:Walk:side:deform", "bird_mesh2motion:Flap:front:all",
         "spider_quaternius:Spider_Walk:top:deform", "cactus_meshopt:Run:side:all"]  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--assets", type=Path, default=shared_assets_dir())
    ap.add_argument("--frames", type=int, default=81)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tracker", default="color")
    ap.add_argument(
        "--solver", default="skeleton", help="kinematics.solver (configs/kinematics/default.yaml: skeleton)"
    )
    args = ap.parse_args()
    print(f"{args.frames} frames at 832x480, tracker={args.tracker}, solver={args.solver}, median of {args.repeats}\n")
    print(
        "| asset | clip | view | joints | detect s | track s | kinematics+lift s | GLB s | total median s | total min s | "
        "CPU median s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for case in CASES:
        name, clip, view, which = case.split(":")
        path = args.assets / f"{name}.glb"
        rig = load_rig(path)
        rc = RunConfig(model=ModelConfig(path=str(path)), camera=CameraConfig(view=view), render=RenderConfig(joints=which),
                       video=VideoConfig(clip=clip, num_frames=args.frames), tracker=TrackerConfig(name=args.tracker),
                       kinematics=KinematicsConfig(solver=args.solver), lift=LiftConfig(), export=ExportConfig(), progress=False)  # fmt: skip
        cond, meta = prepare_conditioning(rc, rig)
        video = render_reference(rig, cond.renderer, rc.video, progress=False)
        cond.renderer.close()
        totals, parts, cpus = [], [], []
        with tempfile.TemporaryDirectory() as d:
            for _ in range(args.repeats):
                from animaspark.pipeline import _Timer

                timer = _Timer()
                t0, c0 = time.perf_counter(), time.process_time()
                ex = extract_motion(video.frames, meta, rig, cond.base_local, cond.camera, rc, timer)
                with timer("export_glb"):
                    export_glb(rig, ex.lift.local, 16.0, Path(d) / "a.glb", nodes=sorted(set(ex.lift.rotated_nodes)
                               | set(ex.lift.nodes.tolist())), translate_nodes=ex.lift.translated_nodes)  # fmt: skip
                totals.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
                parts.append(dict(timer.timings))
        med = {k: statistics.median(p[k] for p in parts) for k in parts[0]}
        print(f"| {name} | {clip} | {view} | {len(meta['joints'])} | {med['detect']:.3f} | {med['track']:.3f} | "
              f"{med['kinematics'] + med['lift']:.3f} | {med['export_glb']:.3f} | {statistics.median(totals):.3f} | "
              f"{min(totals):.3f} | {statistics.median(cpus):.3f} |")  # fmt: skip


if __name__ == "__main__":
    main()
    import os

    print(f"\nload average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
