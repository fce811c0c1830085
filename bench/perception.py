"""Perception benchmark: per-frame processing time, p50/p99, for truth mode and camera mode.

`.venv/bin/python -m bench.perception [--frames N]` prints a table and writes
bench/results/perception.json. Camera frames are rendered once up front (rendering is the
simulator's cost, not perception's) from one simulated placement (services/robot_sim) when it is
importable, else from our own test scene (tests/perception/synthetic.py); the timed part is exactly what the service does per input: `PerceptionCore.on_skeleton`,
`on_base_frame` (marker keypoints + features) and `on_overhead_frame` (cube detection), and,
separately, the same plus decoding the msgpack payload. Floor (issue 4): camera mode <= 10 ms per
frame at 320x240.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import msgspec  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from services.perception.pipeline import PerceptionCore  # noqa: E402
from shared.runtime.config import Settings  # noqa: E402
from shared.workcell.markers import CUBE_SIZE  # noqa: E402
from shared.contract.messages import CameraFrame, HumanSkeleton  # noqa: E402

FLOOR_CAMERA_MS = 10.0
RESULTS = Path(__file__).resolve().parent / "results" / "perception.json"


def _time(fn, items, repeat: int) -> np.ndarray:
    out = []
    for k in range(repeat):
        item = items[k % len(items)]
        t0 = time.perf_counter_ns()
        fn(item)
        out.append(time.perf_counter_ns() - t0)
    return np.array(out) / 1e6


def _skeletons(n: int) -> list[HumanSkeleton]:
    out = []
    for k in range(n):
        t = k / 30
        s = 0.5 * (1 - np.cos(2 * np.pi * (t % 2.0) / 2.0))
        yaw, pitch = 180 + 20 * np.sin(t), 20 + 10 * s
        out.append(HumanSkeleton(
            t=t, palm=np.array([1.0 - 0.4 * s, 0.1 + 0.2 * s, 0.3 - 0.25 * s]),
            elbow=np.array([1.15 - 0.2 * s, 0.18, 0.3 - 0.1 * s]), shoulder=np.array([1.32, 0.2, 0.45]),
            head_pos=np.array([1.35, 0.0, 0.62]),
            head_quat=Rotation.from_euler("ZY", [yaw, pitch], degrees=True).as_quat(scalar_first=True)))
    return out


def _frames(width: int, height: int, n: int) -> tuple[list[CameraFrame], list[CameraFrame]]:
    from tests.perception.synthetic import SyntheticScene

    sc = SyntheticScene(width, height)
    rng = np.random.default_rng(0)
    base, over = [], []
    try:
        for k in range(n):
            s = k / max(n - 1, 1)
            sc.set_marker("palm", (1.0 - 0.4 * s, 0.1 + 0.2 * s, 0.3 - 0.25 * s))
            sc.set_marker("elbow", (1.15 - 0.2 * s, 0.18, 0.3 - 0.1 * s))
            sc.set_marker("shoulder", (1.32, 0.2, 0.45))
            sc.set_body("hand", (1.0 - 0.4 * s, 0.1 + 0.2 * s, 0.3 - 0.25 * s))
            q = Rotation.from_euler("ZY", [180 + rng.uniform(-20, 20), rng.uniform(0, 30)], degrees=True)
            sc.set_body("head", (1.35, 0.0, 0.62), q.as_quat(scalar_first=True))
            base.append(sc.render("base", t=k / 30))
            sc.set_body("cube", (0.5 + 0.3 * s, -0.4 + 0.8 * s, CUBE_SIZE / 2))
            over.append(sc.render("overhead", t=k / 30))
    finally:
        sc.close()
    return base, over


def _sim_frames(width: int, height: int, n: int):
    """Frames and skeletons of one simulated placement (services/robot_sim), or None without it."""
    try:
        from services.robot_sim.sim import Simulator
    except Exception:  # the simulator is optional for this benchmark
        return None
    settings = Settings(sim={"camera_width": width, "camera_height": height})
    sim = Simulator(settings, cameras=False)
    try:
        sim.reset(0)
        plan = sim.start_placement((2, 3), participant_seed=7, seed=42)
        dt = max(plan.t_done + 0.5, 1.0) / n
        base, over, sks = [], [], []
        for _ in range(n):
            sim.step(dt, render=False)
            base.append(sim.render("base"))
            over.append(sim.render("overhead"))
            sks.append(sim.skeleton())
        return base, over, sks
    finally:
        sim.close()


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600, help="timed frames per row")
    ap.add_argument("--scene", choices=("auto", "sim", "synthetic"), default="auto",
                    help="frames from services/robot_sim (auto: when importable) or our test scene")
    args = ap.parse_args(argv)
    rows = []

    def row(name, ms, note=""):
        rows.append({"case": name, "frames": int(len(ms)), "p50_ms": float(np.percentile(ms, 50)),
                     "p99_ms": float(np.percentile(ms, 99)), "mean_ms": float(ms.mean()), "note": note})

    scene = args.scene
    sim_data = {}
    if scene in ("auto", "sim"):
        for w, h in ((320, 240), (640, 480)):
            got = _sim_frames(w, h, 48)
            if got is None:
                if scene == "sim":
                    raise SystemExit("services/robot_sim is not importable")
                break
            sim_data[(w, h)] = got
        scene = "sim" if sim_data else "synthetic"
    truth = PerceptionCore(Settings(perception={"source": "truth"}))
    sks = sim_data[(320, 240)][2] if scene == "sim" else _skeletons(args.frames)
    if scene == "sim":  # the placement's skeletons again and again, with time running on
        period = sks[-1].t - sks[0].t + 1.0 / 30
        sks = [msgspec.structs.replace(sks[k % len(sks)], t=sks[k % len(sks)].t + period * (k // len(sks)))
               for k in range(args.frames)]
    row("truth mode: skeleton -> features", _time(truth.on_skeleton, sks, args.frames), "default sensing model")
    payloads = [s.encode() for s in sks]
    row("truth mode incl. msgpack decode", _time(lambda b: truth.on_skeleton(HumanSkeleton.decode(b)),
                                                 payloads, args.frames))
    for w, h in ((320, 240), (640, 480)):
        base, over = sim_data[(w, h)][:2] if scene == "sim" else _frames(w, h, 24)
        cam = PerceptionCore(Settings(perception={"source": "camera"}))
        row(f"camera mode {w}x{h}: RGB-D -> features", _time(cam.on_base_frame, base, args.frames))
        enc = [f.encode() for f in base]
        row(f"camera mode {w}x{h} incl. decode", _time(lambda b: cam.on_base_frame(CameraFrame.decode(b)),
                                                       enc, args.frames))
        row(f"overhead detection {w}x{h}", _time(cam.on_overhead_frame, over, args.frames), "cube in view")
    cam320 = next(r for r in rows if r["case"] == "camera mode 320x240: RGB-D -> features")
    result = {
        "scene": scene,
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine(),
                    "cores": os.cpu_count()},
        "rows": rows,
        "floor": {"camera_320x240_ms": FLOOR_CAMERA_MS, "measured_p99_ms": cam320["p99_ms"],
                  "met": cam320["p99_ms"] <= FLOOR_CAMERA_MS},
    }
    print(f"frames from: {'services/robot_sim Simulator' if scene == 'sim' else 'tests/perception/synthetic.py'}")
    print(f"{'case':42s} {'frames':>6s} {'p50 ms':>8s} {'p99 ms':>8s} {'mean ms':>8s}")
    for r in rows:
        print(f"{r['case']:42s} {r['frames']:6d} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f} {r['mean_ms']:8.3f}")
    print(f"floor: camera mode 320x240 <= {FLOOR_CAMERA_MS} ms per frame: p99 {cam320['p99_ms']:.2f} ms -> "
          f"{'met' if result['floor']['met'] else 'NOT met'}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
