"""The simulated person moves like the published measurements say, and hides the cube until release."""
from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from services.robot_sim.person import Person, PersonStyle
from shared.workcell.geometry import x_axis
from services.robot_sim.sim import Simulator
from services.robot_sim.world import layout_for
from shared.workcell import markers
from shared.runtime.config import Settings

REGULAR = {"hesitate": False, "change": False, "distract": False, "glance_robot": False, "glance_away": False}
FRAME = 1.0 / 30.0


def _person(seed=3, **style):
    s = Settings()
    base = PersonStyle.draw(seed)
    return Person(s.grid, layout_for(s), seed, base.with_overrides(style) if style else base)


def test_styles_follow_their_documented_distributions():
    styles = [PersonStyle.draw(k) for k in range(400)]
    leads = np.array([s.lead for s in styles])
    assert leads.min() >= 0.1 and leads.max() <= 1.0
    assert leads.mean() == pytest.approx(0.55, abs=0.03)
    assert np.std(leads) == pytest.approx(0.2, abs=0.03)
    reach = np.array([s.reach_s for s in styles])
    assert reach.min() >= 0.7 and reach.max() <= 1.8
    gains = np.array([s.head_yaw_gain for s in styles])
    assert gains.min() >= 0.3 and gains.max() <= 0.9
    assert gains.mean() == pytest.approx(0.62, abs=0.03)
    lefties = sum(s.side == "left" for s in styles) / len(styles)
    assert 0.05 < lefties < 0.16
    assert PersonStyle.draw(11) == PersonStyle.draw(11)


def test_placement_is_deterministic_from_participant_and_placement_seed():
    a, b = _person(5), _person(5)
    pa, pb = a.plan((1, 7), 0.0, 9), b.plan((1, 7), 0.0, 9)
    assert pa.summary() == pb.summary()
    for t in np.linspace(0, pa.t_done, 25):
        np.testing.assert_array_equal(a.pose(t).palm, b.pose(t).palm)
        np.testing.assert_array_equal(a.pose(t).head_quat, b.pose(t).head_quat)
    other = _person(5).plan((1, 7), 0.0, 10)
    assert other.summary() != pa.summary()


def test_palm_speed_profile_is_bell_shaped_with_one_peak_near_mid_reach():
    for seed in range(12):
        p = _person(seed, rest="table", profile="minjerk")
        plan = p.plan((seed % 5, (3 * seed) % 10), 0.0, seed, force=REGULAR)
        ts = np.arange(plan.t_start, plan.t_arrive, FRAME)
        palms = np.array([p.pose(t).palm for t in ts])
        speed = np.linalg.norm(np.diff(palms, axis=0), axis=1) / FRAME
        tm = 0.5 * (ts[1:] + ts[:-1])
        peaks = [k for k in range(1, len(speed) - 1)
                 if speed[k] >= speed[k - 1] and speed[k] > speed[k + 1] and speed[k] > 0.1 * speed.max()]
        assert len(peaks) == 1, f"seed {seed}: {len(peaks)} speed peaks"
        frac = (tm[peaks[0]] - plan.t_start) / (plan.t_arrive - plan.t_start)
        # the drawn approach skew puts the peak a little before mid-reach (slow final approach)
        assert 0.33 < frac < 0.6, f"seed {seed}: peak at {frac:.2f} of the reach"
        assert speed[0] < 0.15 * speed.max() and speed[-1] < 0.15 * speed.max()
        duration = plan.t_arrive - plan.t_start
        assert 0.6 <= duration <= 2.0


def test_hand_never_goes_below_the_table_and_lifts_on_the_way():
    p = _person(2, rest="table")
    plan = p.plan((0, 5), 0.0, 1, force=REGULAR)
    ts = np.arange(0.0, plan.t_done, 0.01)
    z = np.array([p.pose(t).palm[2] for t in ts])
    assert z.min() >= p.layout.table_z + markers.CUBE_SIZE
    straight = max(p.rest_palm[2], plan.target[2])
    assert z.max() > straight + 0.02, "the reach arcs upwards"


def _head_yaw(quat):
    n = x_axis(quat)
    return math.atan2(n[1], n[0])


def test_head_turns_toward_the_target_the_drawn_lead_before_the_hand_arrives():
    for seed, cell in ((1, (1, 0)), (4, (3, 9)), (8, (0, 2))):
        p = _person(seed, head_noise_deg=0.0)
        plan = p.plan(cell, 0.0, seed, force=REGULAR)
        t_fix = plan.t_arrive - plan.lead
        assert 0.1 <= plan.lead <= 1.0
        # sample as the 30 Hz skeleton does
        frames = np.arange(0.0, plan.t_arrive + 0.2, FRAME)
        yaws = np.array([_head_yaw(p.pose(t).head_quat) for t in frames])
        rest = yaws[0]
        moved = np.abs(yaws - rest) > 1e-7
        onset = frames[np.argmax(moved)]
        assert t_fix <= onset <= t_fix + FRAME + 1e-9, f"head onset {onset:.3f} vs lead-implied {t_fix:.3f}"
        final = _head_yaw(p.pose(t_fix + p.style.head_move_s).head_quat) - rest
        half = _head_yaw(p.pose(t_fix + p.style.head_move_s / 2).head_quat) - rest
        assert abs(half) >= 0.4 * abs(final), "the head turn is under way, not a numerical blip"
        t_turned = max(plan.t_arrive, t_fix + p.style.head_move_s)  # a short lead: the head is still turning
        head = p.pose(t_turned).head_pos
        target = p.cell_point(cell)
        gaze_rel = math.atan2(target[1] - head[1], target[0] - head[0]) - math.pi
        gaze_rel = (gaze_rel + math.pi) % (2 * math.pi) - math.pi
        head_rel = (_head_yaw(p.pose(t_turned).head_quat) - math.pi + math.pi) % (2 * math.pi) - math.pi
        if abs(gaze_rel) > math.radians(10):
            assert np.sign(head_rel) == np.sign(gaze_rel), "the head turns toward the target"
            assert head_rel / gaze_rel == pytest.approx(p.style.head_yaw_gain, abs=0.08), \
                "the head covers its drawn share of the horizontal gaze angle"
        assert plan.t_arrive > t_fix, "the gaze leads the hand"


def test_change_of_target_first_heads_for_the_decoy():
    p = _person(6)
    plan = p.plan((2, 8), 0.0, 3, force={"change": True, "hesitate": False, "decoy_cell": (2, 1)})
    assert plan.decoy_cell == (2, 1)
    mid = p.pose(plan.t_switch).palm
    start = p.rest_palm
    decoy = p.cell_point((2, 1))
    target = p.cell_point((2, 8))
    towards_decoy = np.dot(mid[:2] - start[:2], (decoy - start)[:2]) / np.linalg.norm((decoy - start)[:2])
    assert towards_decoy > 0.05
    assert np.linalg.norm(mid[:2] - decoy[:2]) < np.linalg.norm(mid[:2] - target[:2]) + 0.1
    np.testing.assert_allclose(p.pose(plan.t_arrive).palm, plan.target, atol=1e-9)
    kinds = [f.kind for f in plan.fixations]
    assert kinds.index("decoy") < kinds.index("target")


def test_hesitation_pauses_the_hand_mid_reach():
    p = _person(7)
    plan = p.plan((3, 3), 0.0, 2, force={"hesitate": True, "change": False})
    t_h, pause = plan.hesitation
    a, b = p.pose(t_h + 0.02).palm, p.pose(t_h + pause - 0.02).palm
    assert np.linalg.norm(b - a) < 0.005
    assert 0.2 <= pause <= 0.5


def test_fraction_of_irregular_placements_matches_the_style():
    p = _person(9, p_hesitate=0.2, p_change=0.1)
    plans = [p.plan((k % 5, k % 10), 0.0, k) for k in range(300)]
    hes = np.mean([pl.hesitation is not None for pl in plans])
    chg = np.mean([pl.decoy_cell is not None for pl in plans])
    assert hes == pytest.approx(0.2 * 0.9, abs=0.06)
    assert chg == pytest.approx(0.1, abs=0.05)


def test_placed_cube_rests_inside_its_cell(sim):
    for k, cell in enumerate([(0, 0), (4, 9), (2, 5)]):
        plan = sim.start_placement(cell, participant_seed=k, seed=k)
        outs = sim.run_until(plan.t_done + 0.3)
        events = [e.event for o in outs for e in o.events]
        assert events.count("human_start") == 1 and events.count("release") == 1
        assert events.index("human_start") < events.index("release") < events.index("placement_done")
        truth = sim.objects()
        assert len(truth.ids) == 1
        pos = truth.pos[0]
        assert sim.grid.cell_of(pos[0], pos[1]) == cell
        assert pos[2] == pytest.approx(sim.layout.table_z + markers.CUBE_SIZE / 2, abs=0.002)
        # the whole cube lies within the cell
        cx, cy = sim.grid.cell_center(*cell)
        assert max(abs(pos[0] - cx), abs(pos[1] - cy)) + markers.CUBE_SIZE / math.sqrt(2) <= sim.grid.cell / 2
        skel = [s for o in outs for s in o.skeletons]
        held = [s.holding for s in skel]
        assert held[0] and not held[-1]


def test_a_bad_placement_request_is_refused_and_the_sim_keeps_running(sim):
    with pytest.raises(ValueError, match="outside"):
        sim.start_placement((5, 0))
    with pytest.raises(ValueError, match="unknown style"):
        sim.start_placement((1, 1), style={"speed": 3})
    plan = sim.start_placement((1, 1))
    with pytest.raises(ValueError, match="still running"):
        sim.start_placement((1, 2))
    sim.run_until(plan.t_done + 0.1)
    sim.start_placement((1, 2))


def test_cube_is_hidden_from_the_overhead_camera_until_release():
    sim = Simulator(Settings(), cameras=False)
    try:
        plan = sim.start_placement((1, 4), participant_seed=2, seed=5, force=REGULAR)
        cam = sim.renderer("overhead")
        cube_geom = sim.ids.cube_geoms[sim.person_cube]
        times = np.linspace(plan.t_start, plan.t_release - 0.01, 8).tolist() + [plan.t_done + 0.2]
        counts = []
        for t in times:
            sim.run_until(t)
            sim.render("overhead", depth=False)  # applies the person's pose
            seg = cam.segmentation(sim.data)
            counts.append(int(np.sum((seg[..., 0] == cube_geom) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM)))))
        assert counts[:-1] == [0] * (len(times) - 1), f"cube pixels before release: {counts[:-1]}"
        assert counts[-1] > 20, "after release and withdrawal the cube is in view"
    finally:
        sim.close()


def test_a_larger_grid_builds_and_the_person_reaches_its_corners():
    settings = Settings(grid={"n": 10, "m": 20, "cell": 0.05})
    sim = Simulator(settings, cameras=False)
    try:
        for cell in [(0, 0), (9, 19), (5, 10)]:
            plan = sim.start_placement(cell, participant_seed=1, seed=2)
            sim.run_until(plan.t_done + 0.3)
            pos = sim.objects().pos[0]
            assert settings.grid.cell_of(pos[0], pos[1]) == cell
        cam = sim.renderer("overhead")
        corners = [np.array([*settings.grid.cell_center(i, j), settings.grid.table_z]) for i, j in
                   ((0, 0), (9, 19), (0, 19), (9, 0))]
        frame = sim.render("overhead", depth=False)
        T = np.linalg.inv(frame.world_from_camera)
        for c in corners:
            p = T[:3, :3] @ c + T[:3, 3]
            u, v = (frame.K @ (p / p[2]))[:2]
            assert 0 <= u < cam.width and 0 <= v < cam.height, "the overhead camera sees the whole grid"
    finally:
        sim.close()


def test_resting_hands_lie_beyond_the_grid_so_they_never_cover_a_placed_cube():
    s = Settings()
    far_edge = s.grid.x0 + s.grid.n * s.grid.cell
    for seed in range(200):
        person = Person(s.grid, layout_for(s), participant_seed=seed)
        for palm in (person.rest_palm, person.idle_palm):
            assert palm[0] - markers.MARKER_RADIUS > far_edge, (seed, palm)
