"""Planner benchmark: our STOMP versus OMPL RRTConnect + simplification on the same 100 queries.

Queries: random cell-to-cell traversals (traversal poses 0.20 m above the 5 x 10 grid) with a
person's right arm reaching low over the far half of the table (the same scene as the tests);
cells whose traversal pose collides with the arm are left out. Both planners use the same collision
model and the same acceptance check (dense, 0.02 rad, 5 mm clearance), and both results are timed
under the same joint velocity limits: STOMP's trajectory as it comes, OMPL's simplified path spaced
along its arc length with a minimum-jerk profile (``ompl``) and, in addition, after the fallback's
corner smoothing (``ompl+smooth``, what the planner would execute).

Metrics per planner: planning wall time p50/p99 (ms, this process, one thread), success rate,
joint path length (rad, sum of |dq| norms), TCP path length (m), duration (s), peak jerk (rad/s^3,
max over joints and time of the third derivative of a clamped cubic spline through the timed
waypoints).

Time parameterisation (services/planner/timing.py, toppra within the ``express`` preset): its wall
cost per trajectory (p50/p99, ms) from rest and from a running motion's velocity (a preemption at a
random instant of the timed STOMP result, towards a goal near its own, on STOMP's seed), the timed durations against the uniform timing at the
URDF speed limits STOMP's waypoints come with, the blended chain of three stages, and the worst
speed/acceleration of every timed curve as a share of the preset. Beside it, the same takeovers
with ruckig (`Timing.takeover`: from the running curve's position, velocity and acceleration
straight to the goal, jerk-limited; its own path, which nothing here checks for collisions): its
cost, how often it finds one (toppra's "timed from rest" count is how often toppra does not), its
duration against toppra's where both do, its worst share of the preset, and how often its path
passes the planners' acceptance check in the scene (beside the seed path toppra timed). Whole actions: the planning wall
time of a predictive, a definitive (with its motions timed) and a return action, and of a definitive
action with the hand still over the cube (a hover first), without and with SSM acting (its waiting-pose search).

Run: ``.venv/bin/python -m bench.planner [--queries 100] [--seed 0]``; writes bench/results/planner.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from services.planner.collision import World, human_obstacles
from services.planner.kinematics import build_goal_cache, tcp_pose
from services.planner.ompl_fallback import resample_arclength, smooth_path, solve_rrtconnect
from services.planner.stomp import Stomp, StompConfig, quintic_seed, required_duration, seed_duration
from shared.runtime.config import GridConfig
from studies.traversal import traversal_queries

RESULTS = Path(__file__).resolve().parent / "results"


def scene() -> World:
    person = {"palm": np.array([0.70, -0.05, 0.12]), "elbow": np.array([0.90, -0.12, 0.15]),
              "shoulder": np.array([1.10, -0.20, 0.38]), "head_pos": np.array([1.15, 0.0, 0.55])}
    return World(table_z=0.0).with_obstacles(*human_obstacles(person, 0.03))


def peak_jerk(times: np.ndarray, path: np.ndarray) -> float:
    spline = CubicSpline(times, path, bc_type="clamped")
    return float(np.abs(spline(times[:-1] + 1e-9, 3)).max())


def metrics(world: World, path: np.ndarray, duration: float) -> dict:
    times = np.linspace(0.0, duration, len(path))
    _, p = tcp_pose(path)
    return {
        "valid": bool(world.path_valid(path)),
        "joint_length": float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()),
        "tcp_length": float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()),
        "duration": float(duration),
        "peak_jerk": peak_jerk(times, path),
    }


def summarise(rows: list[dict]) -> dict:
    wall = np.array([r["wall_s"] for r in rows]) * 1e3
    ok = [r for r in rows if r["success"]]
    med = (lambda k: float(np.median([r[k] for r in ok]))) if ok else (lambda k: float("nan"))
    return {
        "n": len(rows), "success_rate": len(ok) / len(rows),
        "time_ms_p50": float(np.percentile(wall, 50)), "time_ms_p99": float(np.percentile(wall, 99)),
        "joint_length_rad_median": med("joint_length"), "tcp_length_m_median": med("tcp_length"),
        "duration_s_median": med("duration"), "peak_jerk_median": med("peak_jerk"),
        "peak_jerk_p90": float(np.percentile([r["peak_jerk"] for r in ok], 90)) if ok else float("nan"),
    }


def timing_costs(results: list, seed: int, world: World | None = None) -> dict:
    """toppra's cost and result on STOMP's successful trajectories (module docstring)."""
    from services.planner.timing import Timing
    from shared.workcell import arm
    from shared.workcell.trajectory import JointCurve

    limits = arm.preset("express")
    timing = Timing(limits)
    rng = np.random.default_rng(seed)
    rest_ms, moving_ms, chain_ms, ratio, uniform, timed_d, fallbacks = [], [], [], [], [], [], 0
    takeover_ms, takeover_ratio, takeover_found, takeover_vs_toppra = [], [], 0, []
    seed_valid, takeover_valid, rescued = 0, 0, 0  # (with ``world``) paths that pass the planners' acceptance check
    for res in results:
        t0 = time.perf_counter()
        first = timing.parameterise(res.path, None, res.duration)
        rest_ms.append((time.perf_counter() - t0) * 1e3)
        uniform.append(res.duration)
        timed_d.append(first.duration)
        curve = JointCurve(first.times, first.q, first.dq)
        t_switch = rng.uniform(0.2, 0.8) * first.duration
        q1, v1 = curve.eval(t_switch)
        # a preemption: a new goal near the old one, on STOMP's seed from where the arm is, at its velocity
        goal = np.clip(res.path[-1] + rng.uniform(-0.3, 0.3, 7), arm.LOWER, arm.UPPER)
        nominal = seed_duration(q1, goal, v1, StompConfig(), len(res.path))
        path = quintic_seed(q1, goal, len(res.path), nominal, v1)
        t0 = time.perf_counter()
        second = timing.parameterise(path, v1, nominal)
        moving_ms.append((time.perf_counter() - t0) * 1e3)
        fallbacks += int(second.fallback)
        # the same takeover with ruckig, straight to the goal (its own path, not the seed's)
        t0 = time.perf_counter()
        direct = timing.takeover(q1, v1, goal, curve.accel_many(np.array([t_switch]))[0])
        takeover_ms.append((time.perf_counter() - t0) * 1e3)
        if direct is not None:
            takeover_found += 1
            vel, acc = JointCurve(direct.times, direct.q, direct.dq).peaks()
            takeover_ratio.append(max(float(np.max(vel / limits.velocity)), float(np.max(acc / limits.acceleration))))
            if not second.fallback:
                takeover_vs_toppra.append(direct.duration / second.duration)
            valid = world is not None and bool(world.path_valid(direct.q))
            takeover_valid += int(valid)
            rescued += int(valid and second.fallback)  # one toppra could not time from the velocity
        seed_valid += int(world is not None and bool(world.path_valid(path)))
        t0 = time.perf_counter()
        thirds = np.array_split(res.path, 3)
        chain = timing.parameterise_chain([np.concatenate([thirds[0], thirds[1][:1]]),
                                           np.concatenate([thirds[0][-1:], thirds[1], thirds[2][:1]]),
                                           np.concatenate([thirds[1][-1:], thirds[2]])])
        chain_ms.append((time.perf_counter() - t0) * 1e3)
        for tm in (first, second, *chain):
            vel, acc = JointCurve(tm.times, tm.q, tm.dq).peaks()
            ratio.append(max(float(np.max(vel / limits.velocity)), float(np.max(acc / limits.acceleration))))
    pct = lambda v, q: float(np.percentile(v, q))  # noqa: E731
    return {"n": len(results), "preset": limits.name,
            "rest_ms_p50": pct(rest_ms, 50), "rest_ms_p99": pct(rest_ms, 99),
            "moving_ms_p50": pct(moving_ms, 50), "moving_ms_p99": pct(moving_ms, 99),
            "chain3_ms_p50": pct(chain_ms, 50), "chain3_ms_p99": pct(chain_ms, 99),
            "uniform_duration_s_median": float(np.median(uniform)), "timed_duration_s_median": float(np.median(timed_d)),
            "moving_fallbacks": fallbacks, "max_limit_share": float(np.max(ratio)),
            "takeover_ms_p50": pct(takeover_ms, 50), "takeover_ms_p99": pct(takeover_ms, 99),
            "takeover_found": takeover_found, "takeover_max_limit_share": float(np.max(takeover_ratio)),
            "takeover_duration_vs_toppra_median": float(np.median(takeover_vs_toppra)),
            "takeover_path_valid": takeover_valid if world is not None else None,
            "seed_path_valid": seed_valid if world is not None else None,
            "takeover_valid_where_toppra_fell_back": rescued if world is not None else None}


def action_timings(seed: int, n: int = 30) -> dict:
    """Planning wall time of whole actions from the ready pose: predictive, definitive, return
    (the planner core alone on the lockstep harness, fed scripted messages)."""
    from shared.workcell import arm
    from shared.runtime.config import Settings
    from shared.contract.messages import Heatmap, HumanKeypoints, ObjectDetection, RobotState
    from studies.lockstep import Lockstep, planner_core

    settings = Settings(planner={"ompl_process": False})
    cache = build_goal_cache(settings.grid, settings.planner.traverse_height, settings.planner.pregrasp_clearance,
                             traverse_offset=(settings.planner.traverse_offset_near, settings.planner.traverse_offset_far))

    def planner_only() -> Lockstep:
        return Lockstep(settings, features=None, detection=None, intent=None, planner=planner_core(settings, cache))

    rng = np.random.default_rng(seed)
    pred, defi, ret = [], [], []
    for k in range(n):
        h = planner_only()
        h.publish(RobotState(t=0.0, q=arm.READY_Q, dq=np.zeros(7)))  # no predictive action while holding
        cell = [int(rng.integers(settings.grid.n)), int(rng.integers(settings.grid.m))]
        p = np.zeros(settings.grid.shape, np.float32)
        p[tuple(cell)] = 0.8
        (o,) = h.publish(Heatmap(t=1.0, p=p, p_bar=p, p_hat=0.8, cell=cell))
        pred.append(o.planning_wall_s)
        h2 = planner_only()
        h2.publish(RobotState(t=0.0, q=arm.READY_Q, dq=np.zeros(7), holding=True))
        x, y = settings.grid.cell_center(*cell)
        (o,) = h2.publish(ObjectDetection(t=1.0, detected=True, event="detected",
                                          pos=np.array([x, y, 0.0127]), cell=cell))
        defi.append(o.planning_wall_s)
        (o,) = h2.planner.tick(o.trajectory.times[-1] + 0.01)
        ret.append(o.planning_wall_s)
    # the hand still over the cube: the definitive action waits at a hover; with a safety layer acting
    # (the robot state carries S_p at rest) the planner searches the waiting poses that keep it (ssm.py);
    # timed around the whole call (planning_wall_s is the motion planning alone)
    hover = {"off": [], "ssm": []}
    for k in range(n):
        cell = [int(rng.integers(settings.grid.n)), int(rng.integers(settings.grid.m))]
        x, y = settings.grid.cell_center(*cell)
        palm = np.array([x, y, settings.grid.table_z + 0.055])
        hand = HumanKeypoints(t=1.0, palm=palm, elbow=palm + [0.22, -0.06, 0.05], shoulder=palm + [0.4, -0.15, 0.3],
                              head_pos=np.array([1.15, 0.0, 0.55]), head_normal=np.array([-1.0, 0.0, 0.0]),
                              valid=np.ones(5, bool))
        for mode, extra in (("off", {}), ("ssm", {"safety_rate": 1.0, "safety_rest_m": 0.21, "safety_resume_m": 0.05})):
            h = planner_only()
            h.publish(RobotState(t=1.0, q=arm.READY_Q, dq=np.zeros(7), **extra))
            h.publish(hand)
            t0 = time.perf_counter()  # the whole decision: the waiting-pose search comes before the planning
            (o,) = h.publish(ObjectDetection(t=1.05, detected=True, event="detected",
                                             pos=np.array([x, y, 0.0127]), cell=cell))
            hover[mode].append(time.perf_counter() - t0)
            assert o.trajectory is not None and o.trajectory.stage == "hover", o.status.note
    ms = lambda v, q: float(np.percentile(np.array(v) * 1e3, q))  # noqa: E731
    return {"n": n, "predictive_ms_p50": ms(pred, 50), "predictive_ms_p99": ms(pred, 99),
            "definitive_ms_p50": ms(defi, 50), "definitive_ms_p99": ms(defi, 99),
            "return_ms_p50": ms(ret, 50), "return_ms_p99": ms(ret, 99),
            "hover_ms_p50": ms(hover["off"], 50), "hover_ms_p99": ms(hover["off"], 99),
            "hover_ssm_ms_p50": ms(hover["ssm"], 50), "hover_ssm_ms_p99": ms(hover["ssm"], 99)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ompl-time", type=float, default=1.0)
    args = ap.parse_args(argv)
    world = scene()
    qs = traversal_queries(build_goal_cache(GridConfig(), 0.20, 0.05), world, args.queries, args.seed)
    cfg = StompConfig()
    stomp = Stomp(cfg, seed=args.seed)
    rows: dict[str, list[dict]] = {"stomp": [], "ompl": [], "ompl+smooth": []}
    solved = []
    seeds_free = 0
    for a, b, q0, qg in qs:
        t0 = time.perf_counter()
        res = stomp.solve(world, q0, qg)
        wall = time.perf_counter() - t0
        seeds_free += res.seed_valid
        m = metrics(world, res.path, res.duration)
        rows["stomp"].append({"from": a, "to": b, "wall_s": wall, "success": res.collision_free and m["valid"],
                              "iterations": res.iterations, **m})
        if res.collision_free and m["valid"]:
            solved.append(res)
        t0 = time.perf_counter()
        o = solve_rrtconnect(world, q0, qg, args.ompl_time, resolution=0.005, seed=args.seed)
        wall = time.perf_counter() - t0
        if o.path is None:
            for key in ("ompl", "ompl+smooth"):
                rows[key].append({"from": a, "to": b, "wall_s": wall, "success": False, "peak_jerk": np.nan})
            continue
        raw = resample_arclength(o.path, cfg.n_waypoints, "minjerk")
        m = metrics(world, raw, required_duration(raw, cfg.velocity_scale, cfg.min_duration))
        rows["ompl"].append({"from": a, "to": b, "wall_s": wall, "success": m["valid"], **m})
        t1 = time.perf_counter()
        sm = smooth_path(world, o.path, cfg.n_waypoints)
        wall_s = wall + time.perf_counter() - t1
        m = metrics(world, sm, required_duration(sm, cfg.velocity_scale, cfg.min_duration))
        rows["ompl+smooth"].append({"from": a, "to": b, "wall_s": wall_s, "success": m["valid"], **m})
    summary = {k: summarise(v) for k, v in rows.items()}
    out = {"queries": len(qs), "seed": args.seed, "stomp_seed_already_valid": seeds_free,
           "summary": summary, "rows": rows,
           "note": "2-core shared machine; wall times in one Python thread; OMPL validity checks are Python callbacks"}
    header = f"{'planner':<12} {'success':>8} {'p50 ms':>8} {'p99 ms':>8} {'joint rad':>10} {'tcp m':>7} " \
             f"{'dur s':>6} {'jerk med':>10} {'jerk p90':>10}"
    print(f"{len(qs)} traversal queries around a person's arm ({seeds_free} with an already valid STOMP seed)")
    print(header)
    for k, s in summary.items():
        print(f"{k:<12} {s['success_rate']:>8.2f} {s['time_ms_p50']:>8.1f} {s['time_ms_p99']:>8.1f} "
              f"{s['joint_length_rad_median']:>10.2f} {s['tcp_length_m_median']:>7.2f} {s['duration_s_median']:>6.2f} "
              f"{s['peak_jerk_median']:>10.1f} {s['peak_jerk_p90']:>10.1f}")
    hard = [r for r in rows["stomp"] if r["iterations"] > 0]
    if hard:
        w = np.array([r["wall_s"] for r in hard]) * 1e3
        print(f"STOMP on the {len(hard)} queries whose seed collides: p50 {np.median(w):.1f} ms, "
              f"p99 {np.percentile(w, 99):.1f} ms, success {np.mean([r['success'] for r in hard]):.2f}")
        out["stomp_hard"] = {"n": len(hard), "time_ms_p50": float(np.median(w)),
                             "time_ms_p99": float(np.percentile(w, 99))}
    tc = out["timing"] = timing_costs(solved, args.seed, world)
    print(f"time parameterisation (toppra, {tc['preset']} preset, {tc['n']} STOMP trajectories): from rest p50 "
          f"{tc['rest_ms_p50']:.2f} ms / p99 {tc['rest_ms_p99']:.2f} ms; from a running motion p50 "
          f"{tc['moving_ms_p50']:.2f} ms / p99 {tc['moving_ms_p99']:.2f} ms ({tc['moving_fallbacks']} timed from rest); "
          f"3 blended stages p50 {tc['chain3_ms_p50']:.2f} ms")
    print(f"  duration median {tc['timed_duration_s_median']:.2f} s (uniform timing at the URDF speeds: "
          f"{tc['uniform_duration_s_median']:.2f} s); worst share of the preset's limits {tc['max_limit_share']:.3f}")
    print(f"  ruckig takeover from the same running states straight to the goal (Timing.takeover, its own path): "
          f"p50 {tc['takeover_ms_p50']:.2f} ms / p99 {tc['takeover_ms_p99']:.2f} ms, found {tc['takeover_found']} of "
          f"{tc['n']}, duration {tc['takeover_duration_vs_toppra_median']:.3f} x toppra's where toppra found one; "
          f"worst share of the preset {tc['takeover_max_limit_share']:.3f}; its path passes the acceptance check "
          f"around the person's arm {tc['takeover_path_valid']} times (the seed path toppra times: {tc['seed_path_valid']}), "
          f"{tc['takeover_valid_where_toppra_fell_back']} of them where toppra timed from rest")
    out["actions"] = action_timings(args.seed)
    a = out["actions"]
    print(f"whole actions (ActionManager, no person): predictive p50 {a['predictive_ms_p50']:.1f} ms, "
          f"definitive (no person: pre-grasp, grasp, lift + close) p50 {a['definitive_ms_p50']:.1f} ms / p99 {a['definitive_ms_p99']:.1f} ms, "
          f"return (2 motions + drop) p50 {a['return_ms_p50']:.1f} ms; definitive with the hand over the cube "
          f"(a hover) p50 {a['hover_ms_p50']:.1f} ms / p99 {a['hover_ms_p99']:.1f} ms, the same with SSM acting "
          f"(the waiting-pose search, ssm.py) p50 {a['hover_ssm_ms_p50']:.1f} ms / p99 {a['hover_ssm_ms_p99']:.1f} ms")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "planner.json").write_text(json.dumps(out, indent=1, default=lambda x: x if not isinstance(x, tuple) else list(x)))
    return out


if __name__ == "__main__":
    main()
