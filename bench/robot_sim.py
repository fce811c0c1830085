"""Benchmark of robot_sim: physics speed, camera frame rates, realtime with both cameras at 30 Hz.

Run: ``.venv/bin/python -m bench.robot_sim [--quick]``. Prints a table and writes
bench/results/robot_sim.json. Floors (issue 3): physics >= 20x real time; both cameras at 320x240
rendered at 30 Hz each while running in real time.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import services.robot_sim  # noqa: F401  (chooses MUJOCO_GL before mujoco is imported)
import mujoco
import numpy as np

from services.robot_sim.executor import joint_move
from services.robot_sim.sim import CAMERA_NAMES, Simulator
from shared.workcell import arm
from shared.runtime.config import Settings

RESULTS = Path(__file__).resolve().parent / "results" / "robot_sim.json"


def bench_raw_physics(seconds: float) -> dict:
    sim = Simulator(Settings(), cameras=False)
    m, d = sim.model, sim.data
    n = int(seconds / sim.dt)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        mujoco.mj_step(m, d)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim.close()
    return {"steps_per_s": n / wall, "x_realtime": n * sim.dt / wall, "x_realtime_cpu": n * sim.dt / cpu}


def bench_sim_loop(seconds: float, chunk: float = 0.01) -> dict:
    """The full core loop: executor + person + events + outputs, arm moving, a placement running.

    ``chunk``: sim seconds per `Simulator.step` call (0.01 = one robot-state period, as the service
    steps; a lockstep study ticking at 30 Hz would call it every 1/30 s).
    """
    sim = Simulator(Settings(), cameras=False)
    sim.start_placement((2, 4), participant_seed=1, seed=1)
    target = arm.READY_Q + np.array([0.4, 0.2, -0.2, -0.3, 0.3, 0.2, 0.4])
    t0, c0 = time.perf_counter(), time.process_time()
    steps = 0
    while sim.t < seconds:
        if sim.executor.finished(sim.t):
            q = sim.robot_state().q
            sim.submit_trajectory(joint_move(q, target if np.linalg.norm(q - target) > 0.1 else arm.READY_Q,
                                             sim.t, speed=0.6))
        sim.planner_alive()
        sim.step(chunk)
        steps += int(round(chunk / sim.dt))
        if sim.plan is not None and sim.t > sim.plan.t_done + 0.2:
            sim.start_placement((int(sim.t) % 5, int(7 * sim.t) % 10), participant_seed=1, seed=int(sim.t))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim.close()
    return {"steps_per_s": steps / wall, "x_realtime": sim.t / wall, "x_realtime_cpu": sim.t / cpu}


def bench_cameras(width: int, height: int, frames: int) -> dict:
    sim = Simulator(Settings(sim={"camera_width": width, "camera_height": height}), cameras=False)
    plan = sim.start_placement((1, 3), participant_seed=2, seed=2)
    sim.run_until(plan.t_start + 0.5)
    out = {}
    for depth in (False, True):
        for name in CAMERA_NAMES:
            sim.render(name, depth=depth)  # warm up the context
        t0 = time.perf_counter()
        for _ in range(frames):
            for name in CAMERA_NAMES:
                sim.render(name, depth=depth)
        wall = time.perf_counter() - t0
        out["rgbd" if depth else "rgb"] = {"pair_fps": frames / wall, "ms_per_frame": 1000 * wall / (2 * frames)}
    sim.close()
    return out


def bench_realtime(seconds: float, width: int = 320, height: int = 240, hz: float = 30.0) -> dict:
    """The service's pacing loop in-process (no Zenoh): rate 1, both cameras RGB-D at ``hz``.

    Every output is also encoded (msgpack), as the service does before publishing.
    """
    settings = Settings(sim={"camera_width": width, "camera_height": height, "cameras": True},
                        rates={"camera_hz": hz})
    sim = Simulator(settings)
    sim.start_placement((2, 2), participant_seed=3, seed=3)
    for name in CAMERA_NAMES:
        sim.render(name)  # create the contexts before the clock starts
    chunk = 1.0 / settings.rates.robot_state_hz
    frames = {n: 0 for n in CAMERA_NAMES}
    lags = []
    t_start_sim = sim.t
    wall0 = time.monotonic()
    encoded_bytes = 0
    while sim.t - t_start_sim < seconds:
        target = t_start_sim + (time.monotonic() - wall0)
        if sim.t >= target:
            time.sleep(min(sim.t - target + 0.0005, 0.02))
            continue
        out = sim.step(chunk)
        for msg in (*out.robot_states, *out.skeletons, *out.objects, *out.events, *out.frames, out.clock):
            encoded_bytes += len(msg.encode())
        for f in out.frames:
            frames[f.name] += 1
        lags.append(max(0.0, (t_start_sim + time.monotonic() - wall0) - sim.t))
        if sim.plan is not None and sim.t > sim.plan.t_done + 0.1:
            sim.start_placement((1, 7), participant_seed=3, seed=int(sim.t))
    wall = time.monotonic() - wall0
    sim_s = sim.t - t_start_sim
    sim.close()
    return {
        "sim_s": sim_s, "wall_s": wall, "x_realtime": sim_s / wall,
        "fps_per_camera_wall": {n: frames[n] / wall for n in frames},
        "frames_per_sim_s": {n: frames[n] / sim_s for n in frames},
        "lag_p50_ms": 1000 * float(np.percentile(lags, 50)), "lag_max_ms": 1000 * float(np.max(lags)),
        "MB_per_s": encoded_bytes / wall / 1e6,
    }


def bench_service(seconds: float, width: int = 320, height: int = 240) -> dict:
    """The real service process over Zenoh (router + robot_sim), cameras on: what a subscriber gets."""
    import socket
    import subprocess
    import sys

    from shared.runtime.bus import Bus, BusError
    from shared.contract.messages import CameraFrame, RobotState, StatusRequest

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        port = so.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    env = dict(os.environ, HANDOVER_ZENOH__ROUTER=endpoint, HANDOVER_SIM__CAMERAS="true",
               HANDOVER_SIM__CAMERA_WIDTH=str(width), HANDOVER_SIM__CAMERA_HEIGHT=str(height))
    root = Path(__file__).resolve().parents[1]
    procs = [subprocess.Popen([sys.executable, "-m", "tools.cli", "router"], cwd=root, env=env,
                              stderr=subprocess.DEVNULL)]
    try:
        time.sleep(1.0)
        procs.append(subprocess.Popen([sys.executable, "-m", "services.robot_sim"], cwd=root, env=env,
                                      stderr=subprocess.DEVNULL))
        settings = Settings(zenoh={"mode": "client", "router": endpoint})
        with Bus(settings, "bench") as bus:
            deadline = time.monotonic() + 60
            while True:
                try:
                    bus.request(bus.keys.sim_state, StatusRequest(t=0.0), timeout=1.0)
                    break
                except BusError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.3)
            time.sleep(1.0)  # let the renderers warm up
            counts = {"base": 0, "overhead": 0, "state": 0}
            latest_t = {"t": 0.0}

            def count(name):
                def cb(msg):
                    counts[name] += 1
                    latest_t["t"] = max(latest_t["t"], msg.t)
                return cb

            bus.subscribe(bus.keys.camera("base"), CameraFrame, count("base"))
            bus.subscribe(bus.keys.camera("overhead"), CameraFrame, count("overhead"))
            bus.subscribe(bus.keys.robot_state, RobotState, count("state"))
            time.sleep(0.5)
            c0, t0, w0 = dict(counts), latest_t["t"], time.monotonic()
            time.sleep(seconds)
            wall = time.monotonic() - w0
            c1, t1 = dict(counts), latest_t["t"]
            state = bus.request(bus.keys.sim_state, StatusRequest(t=0.0), timeout=2.0)
        return {
            "wall_s": wall, "sim_s": t1 - t0, "x_realtime": (t1 - t0) / wall,
            "received_fps": {k: (c1[k] - c0[k]) / wall for k in ("base", "overhead")},
            "robot_state_hz": (c1["state"] - c0["state"]) / wall,
            "service_lag_s": state.data.get("realtime", {}).get("lag_s"),
        }
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="shorter runs")
    args = ap.parse_args()
    q = args.quick
    res: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                             "mujoco": mujoco.__version__, "gl": os.environ.get("MUJOCO_GL")}}
    res["physics_raw"] = bench_raw_physics(2.0 if q else 10.0)
    res["physics_sim_loop"] = bench_sim_loop(3.0 if q else 15.0)
    res["physics_sim_loop_30hz_ticks"] = bench_sim_loop(3.0 if q else 15.0, chunk=1 / 30)
    res["cameras_320x240"] = bench_cameras(320, 240, 20 if q else 60)
    res["cameras_640x480"] = bench_cameras(640, 480, 10 if q else 30)
    res["realtime_320x240_30hz"] = bench_realtime(3.0 if q else 10.0)
    res["realtime_640x480_30hz"] = bench_realtime(2.0 if q else 5.0, 640, 480)
    res["service_zenoh_320x240"] = bench_service(3.0 if q else 8.0)
    floors = {
        "physics >= 20x real time (full sim loop)": res["physics_sim_loop"]["x_realtime"] >= 20.0,
        "both cameras 320x240 at 30 Hz in real time": (
            min(res["realtime_320x240_30hz"]["frames_per_sim_s"].values()) >= 29.5
            and res["realtime_320x240_30hz"]["x_realtime"] >= 0.98),
        "service over Zenoh delivers both cameras 320x240 at >= 29 fps (wall)": (
            min(res["service_zenoh_320x240"]["received_fps"].values()) >= 29.0),
    }
    res["floors"] = floors

    rows = [
        ("physics, raw mj_step", f"{res['physics_raw']['steps_per_s']:,.0f} steps/s",
         f"{res['physics_raw']['x_realtime']:.1f}x real time (per CPU second: "
         f"{res['physics_raw']['x_realtime_cpu']:.1f}x)"),
        ("physics, full sim loop (arm + person + events)", f"{res['physics_sim_loop']['steps_per_s']:,.0f} steps/s",
         f"{res['physics_sim_loop']['x_realtime']:.1f}x real time (per CPU second: "
         f"{res['physics_sim_loop']['x_realtime_cpu']:.1f}x)"),
        ("physics, full sim loop, stepped in 1/30 s ticks", f"{res['physics_sim_loop_30hz_ticks']['steps_per_s']:,.0f} steps/s",
         f"{res['physics_sim_loop_30hz_ticks']['x_realtime']:.1f}x real time (per CPU second: "
         f"{res['physics_sim_loop_30hz_ticks']['x_realtime_cpu']:.1f}x)"),
    ]
    for size in ("320x240", "640x480"):
        c = res[f"cameras_{size}"]
        rows.append((f"both cameras {size}, RGB", f"{c['rgb']['pair_fps']:.1f} fps each",
                     f"{c['rgb']['ms_per_frame']:.1f} ms/frame"))
        rows.append((f"both cameras {size}, RGB-D", f"{c['rgbd']['pair_fps']:.1f} fps each",
                     f"{c['rgbd']['ms_per_frame']:.1f} ms/frame"))
        r = res[f"realtime_{size}_30hz"]
        rows.append((f"realtime, both RGB-D {size} @30 Hz", f"{min(r['frames_per_sim_s'].values()):.1f} frames/sim s",
                     f"{r['x_realtime']:.2f}x, lag p50 {r['lag_p50_ms']:.1f} ms max {r['lag_max_ms']:.0f} ms"))
    sv = res["service_zenoh_320x240"]
    rows.append(("service process over Zenoh, both RGB-D 320x240",
                 f"{min(sv['received_fps'].values()):.1f} fps received",
                 f"{sv['x_realtime']:.2f}x real time, robot state {sv['robot_state_hz']:.0f} Hz"))
    w = max(len(r[0]) for r in rows)
    print(f"{'measure'.ljust(w)} | {'value':>22} | note")
    print("-" * (w + 60))
    for name, val, note in rows:
        print(f"{name.ljust(w)} | {val:>22} | {note}")
    for k, v in floors.items():
        print(f"floor: {k}: {'MET' if v else 'NOT MET'}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(res, indent=2))
    print(f"load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores "
          "(wall-clock figures shrink when other jobs share the CPUs; 'per CPU second' does not)")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
