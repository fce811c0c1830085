"""Perception on the simulator's own renders (services/robot_sim): whole placements, real cameras.

Skipped when the simulator cannot be imported. Camera size: the simulator default, 320 x 240.
"""
import math

import numpy as np
import pytest

sim_module = pytest.importorskip("services.robot_sim.sim", reason="services/robot_sim is not available")

from services.perception.camera import FACE_MARKER_RADIUS, FACE_MODEL, MarkerKeypointDetector  # noqa: E402
from services.perception.detection import ObjectDetector  # noqa: E402
from services.perception.features import head_normal_from_quat  # noqa: E402
from shared.runtime.config import Settings  # noqa: E402
from shared.workcell.markers import CUBE_SIZE  # noqa: E402

SETTINGS = Settings()
GRID = SETTINGS.grid
FPS = 30.0


@pytest.fixture(scope="module")
def sim():
    s = sim_module.Simulator(SETTINGS, cameras=False)
    yield s
    s.close()


def _angle_deg(a, b):
    return math.degrees(math.acos(float(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_the_face_model_is_the_simulated_persons_face():
    from services.robot_sim import world
    import mujoco

    model, _ = world.build_model(SETTINGS)
    for name, pos in FACE_MODEL.items():
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"marker_{name}")
        np.testing.assert_allclose(model.geom_pos[gid], pos, atol=1e-9)
        assert model.geom_size[gid][0] == pytest.approx(FACE_MARKER_RADIUS[name])


def _visible_pixels(sim, seg, geom_ids):
    ids = seg[..., 0]
    return {name: int((ids == gid).sum()) for name, gid in geom_ids.items()}


def _disc_px(frame, point, radius):
    cam = frame.world_from_camera[:3, :3].T @ (point - frame.world_from_camera[:3, 3])
    return math.pi * (frame.K[0, 0] * radius / cam[2]) ** 2


@pytest.mark.parametrize("cell,participant", [((2, 3), 7), ((4, 8), 2), ((0, 0), 11), ((0, 9), 3)])
def test_camera_mode_keypoints_over_a_whole_placement_are_within_1p5_cm_and_the_head_normal_within_5_deg(
        sim, cell, participant):
    """Every reported keypoint is within 1.5 cm and every head normal within 5 deg of the truth;
    a marker the camera cannot see at all (segmentation: no pixel) is never reported, and one that
    shows at least 60 % of its disc is always reported."""
    import mujoco

    sim.reset(0)
    plan = sim.start_placement(cell, participant_seed=participant, seed=1)
    det = MarkerKeypointDetector(SETTINGS.perception.keypoints)
    geom_ids = {n: mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, f"marker_{n}")
                for n in ("palm", "elbow", "shoulder", *FACE_MODEL)}
    errors = {n: [] for n in ("palm", "elbow", "shoulder", "head_pos")}
    normal_err, invented, missed, frames = [], [], [], 0
    while sim.t < plan.t_done + 0.3:
        sim.step(1 / FPS, render=False)
        frame, truth = sim.render("base"), sim.skeleton()
        seen = _visible_pixels(sim, sim.renderer("base").segmentation(sim.data), geom_ids)
        kp = det.detect(frame)
        frames += 1
        for name, errs in errors.items():
            got = getattr(kp, name)
            if got is not None:
                errs.append(float(np.linalg.norm(got - getattr(truth, name))))
            if name == "head_pos":
                continue
            if got is not None and seen[name] == 0:
                invented.append((round(sim.t, 3), name))
            full = _disc_px(frame, getattr(truth, name), 0.02)
            if got is None and seen[name] >= 0.6 * full:
                missed.append((round(sim.t, 3), name, seen[name], round(full, 1)))
        if kp.head_normal is not None:
            normal_err.append(_angle_deg(kp.head_normal, head_normal_from_quat(truth.head_quat)))
        elif all(seen[n] > 0 for n in FACE_MODEL):
            missed.append((round(sim.t, 3), "head", min(seen[n] for n in FACE_MODEL)))
    for name, errs in errors.items():
        assert not errs or max(errs) < 0.015, f"{name}: max error {max(errs):.4f} m"
    assert normal_err and max(normal_err) < 5.0
    assert not invented, f"reported although not visible: {invented}"
    assert not missed, f"visible but not reported: {missed}"
    assert len(errors["palm"]) >= 0.5 * frames and len(normal_err) >= 0.8 * frames


def _place_random(sim, rng, margin=0.01):
    i, j = int(rng.integers(GRID.n)), int(rng.integers(GRID.m))
    cx, cy = GRID.cell_center(i, j)
    x = cx + rng.uniform(-1, 1) * (GRID.cell / 2 - margin)
    y = cy + rng.uniform(-1, 1) * (GRID.cell / 2 - margin)
    sim.reset(0)
    sim.put_cube((x, y), float(rng.uniform(0, math.pi)))
    sim.step(0.1, render=False)  # let it settle on the table
    return (i, j)


def test_the_cube_is_found_in_the_right_cell_within_1_cm_in_200_of_200_random_placements(sim):
    """Cubes put on the table at random (no person action; the person's hands rest at the far edge,
    so a cube in the far row may lie beside a hand: then it is reported after `hand_veto_s`)."""
    rng = np.random.default_rng(7)
    cfg = SETTINGS.perception.detection
    right, errors, beside_hand = 0, [], 0
    for k in range(200):
        cell = _place_random(sim, rng)
        truth = sim.objects().pos[0]
        det = ObjectDetector(cfg, GRID)
        msgs = []
        frame = None
        for n in range(int(FPS * (cfg.hand_veto_s + 0.5))):
            if n < cfg.debounce_frames:
                sim.step(1 / FPS, render=False)
                frame = sim.render("overhead")
            frame.t = sim.t + n / FPS  # nothing moves any more: the same image, later
            msgs.append(det.step(frame))
            if msgs[-1].detected:
                break
        assert [m.event for m in msgs].count("detected") == 1, (k, det.finder.last_rejects)
        beside_hand += det.counters["detected_beside_hand"]
        hit = msgs[-1]
        right += hit.cell == list(cell)
        errors.append(float(np.linalg.norm(hit.pos - truth)))
    assert right == 200
    assert max(errors) < 0.01, f"max error {max(errors):.4f} m"
    assert beside_hand < 20


def _whole_placement(sim, cell, participant, seed):
    sim.reset(0)
    plan = sim.start_placement(cell, participant_seed=participant, seed=seed)
    det = ObjectDetector(SETTINGS.perception.detection, GRID)
    detections = []
    while sim.t < plan.t_done + SETTINGS.perception.detection.hand_veto_s + 0.5:
        sim.step(1 / FPS, render=False)
        msg = det.step(sim.render("overhead"))
        if msg.detected:
            detections.append((msg, bool(sim.objects().held_by_human[0])))
    return plan, detections, sim.objects().pos[0]


def _cube_top_visible_frac(sim):
    """Fraction of the cube's top face the overhead camera sees (segmentation; test-only truth)."""
    import mujoco

    gid = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, f"{sim.objects().ids[0]}_geom")
    assert gid >= 0
    frame = sim.render("overhead")
    seg = sim.renderer("overhead").segmentation(sim.data)[..., 0]
    h, w = frame.depth.shape
    vv, uu = np.mgrid[0:h, 0:w]
    k, pose = frame.K, frame.world_from_camera
    rays = np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1], np.ones((h, w))], axis=-1)
    z = pose[2, 3] + frame.depth * (rays @ pose[2, :3])
    top = (seg == gid) & (np.abs(z - (GRID.table_z + CUBE_SIZE)) < 0.001)
    face_px = (k[0, 0] * CUBE_SIZE / (pose[2, 3] - GRID.table_z - CUBE_SIZE)) ** 2
    return float(top.sum()) / face_px


def _check_placement(plan, detections, truth, cell):
    assert detections, "the cube was never reported after the release"
    assert all(not held for _, held in detections), "reported while the cube was in the hand"
    first = detections[0][0]
    assert first.event == "detected" and first.t > plan.t_release
    assert first.cell == list(cell) and first.cell == list(GRID.cell_of(*truth[:2]))
    assert np.linalg.norm(first.pos - truth) < 0.01
    return first.t - plan.t_release


@pytest.mark.parametrize("cell,participant,seed", [((2, 3), 7, 42), ((4, 9), 3, 5), ((0, 5), 12, 9)])
def test_nothing_is_reported_while_the_cube_is_in_the_hand_and_it_is_found_after_release(
        sim, cell, participant, seed):
    plan, detections, truth = _whole_placement(sim, cell, participant, seed)
    delay = _check_placement(plan, detections, truth, cell)
    assert delay < 1.5


@pytest.mark.slow
def test_200_whole_simulated_placements_are_each_detected_once_in_the_right_cell_never_in_the_hand(sim):
    """200 random whole placements. Never a report while the cube is in the hand. Every cube whose
    top the overhead camera sees at the end (>= 75 % of it, by segmentation) is reported in its
    cell within 1 cm; cubes partly covered by the person's resting hand (the simulated rest pose
    lies over the far row) are counted, not checked."""
    rng = np.random.default_rng(11)
    delays, covered, missed_cell = [], [], 0
    for k in range(200):
        cell = (int(rng.integers(GRID.n)), int(rng.integers(GRID.m)))
        plan, detections, truth = _whole_placement(sim, cell, int(rng.integers(1000)), k)
        assert all(not held for _, held in detections), f"placement {k}: reported while in the hand"
        if GRID.cell_of(*truth[:2]) != cell:
            missed_cell += 1  # the person's own placement noise put it elsewhere
            continue
        if _cube_top_visible_frac(sim) < 0.75:
            covered.append((k, cell))
            continue
        delays.append(_check_placement(plan, detections, truth, cell))
    print(f"visible {len(delays)}, covered by the resting hand {covered}, off the aimed cell {missed_cell}, "
          f"release-to-detection p50 {np.median(delays):.3f} s p95 {np.percentile(delays, 95):.3f} s")
    assert len(covered) <= 20 and missed_cell <= 10
    assert np.percentile(delays, 95) < 2.0
