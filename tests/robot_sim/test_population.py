"""The simulated participants differ in body, handedness, rest, reach and gaze, each as documented."""
from __future__ import annotations

import services.robot_sim  # noqa: F401  (chooses MUJOCO_GL before mujoco is imported)
import mujoco
import numpy as np
import pytest

from services.robot_sim import anthropometry as anthro
from services.robot_sim.person import Person, PersonStyle
from services.robot_sim.person_style import RESTS
from services.robot_sim.sim import Simulator
from services.robot_sim.world import layout_for
from shared.runtime.config import Settings

S = Settings()
REGULAR = {"hesitate": False, "change": False, "distract": False, "glance_robot": False, "glance_away": False}
SHORT, TALL = {"stature": 1.50}, {"stature": 1.92}


def _person(seed=3, **overrides):
    return Person(S.grid, layout_for(S), seed, PersonStyle.draw(seed).with_overrides(overrides))


def test_the_same_seed_gives_the_same_participant_and_pose():
    assert PersonStyle.draw(21) == PersonStyle.draw(21)
    a, b = _person(21), _person(21)
    pa, pb = a.plan((3, 2), 4.0, 5), b.plan((3, 2), 4.0, 5)
    assert pa.summary() == pb.summary()
    for t in np.linspace(0.0, pa.t_done + 20.0, 60):
        np.testing.assert_array_equal(a.pose(t).palm, b.pose(t).palm)
        np.testing.assert_array_equal(a.pose(t).elbow, b.pose(t).elbow)


def test_body_sizes_lie_in_the_stated_range_and_follow_stature():
    styles = [PersonStyle.draw(k) for k in range(500)]
    h = np.array([s.stature for s in styles])
    lo, hi = anthro.STATURE_RANGE
    assert h.min() >= lo and h.max() <= hi
    assert np.mean(h < anthro.SHORT_BELOW) == pytest.approx(0.10, abs=0.04)
    assert np.mean(h > anthro.TALL_ABOVE) == pytest.approx(0.10, abs=0.04)
    for s in styles:
        assert s.upper_arm / s.stature == pytest.approx(anthro.UPPER_ARM_RATIO, rel=0.081)
        assert s.forearm / s.stature == pytest.approx(anthro.FOREARM_RATIO, rel=0.081)
    assert anthro.stature_cdf(anthro.SHORT_BELOW) == pytest.approx(0.10, abs=1e-6)


@pytest.mark.parametrize("body", [SHORT, TALL], ids=["short", "tall"])
def test_segment_lengths_hold_in_every_frame_of_a_placement(body):
    for rest in RESTS:
        p = _person(4, rest=rest, **body)
        for cell in ((0, 0), (0, 9), (4, 5)):
            plan = p.plan(cell, 2.0, 1)
            for t, pose in p.poses(0.0, plan.t_done + 1.0):
                assert np.linalg.norm(pose.elbow - pose.shoulder) == pytest.approx(p.style.upper_arm, abs=1e-9)
                assert np.linalg.norm(pose.palm - pose.elbow) == pytest.approx(p.style.forearm, abs=1e-9)


@pytest.mark.parametrize("profile", ["minjerk", "skewed"])
@pytest.mark.parametrize("rest", RESTS)
def test_the_palm_ends_at_the_cube_target_for_every_rest_and_profile(rest, profile):
    for seed in range(4):
        p = _person(seed, rest=rest, profile=profile)
        plan = p.plan((seed % 5, (7 * seed) % 10), 3.0, seed)
        np.testing.assert_allclose(p.pose(plan.t_arrive).palm, plan.target, atol=1e-9)
        np.testing.assert_allclose(p.pose(plan.t_start).palm, p.rest_palm, atol=1e-9)
        np.testing.assert_allclose(p.pose(plan.t_done).palm, p.rest_palm, atol=1e-9)


def test_a_left_hander_is_the_mirror_image_of_a_right_hander():
    base = {"seat_dy": 0.0, "rest": "table"}
    right, left = _person(8, side="right", **base), _person(8, side="left", **base)
    cell = (1, 2)
    pr = right.plan(cell, 0.0, 3, force=REGULAR)
    pl = left.plan((cell[0], S.grid.m - 1 - cell[1]), 0.0, 3, force=REGULAR)
    yc = right.hip[1]

    def mirror(v):
        return np.array([v[0], 2 * yc - v[1], v[2]])

    assert pr.t_arrive == pl.t_arrive
    for t in np.arange(0.0, pr.t_done + 2.0, 0.05):
        a, b = right.pose(t), left.pose(t)
        for name in ("palm", "elbow", "shoulder"):
            np.testing.assert_allclose(getattr(b, name), mirror(getattr(a, name)), atol=1e-9, err_msg=name)
        assert b.shoulder[1] < yc < a.shoulder[1], "the left-hander's active arm is on their left (world -y)"


def _rest_palms(p, seconds=30.0):
    return np.array([p.pose(t).palm for t in np.arange(0.0, seconds, 1 / 30)])


@pytest.mark.parametrize("rest", RESTS)
def test_a_30_s_rest_stays_in_its_region_and_fidgets_within_their_amplitude(rest):
    table_z = S.grid.table_z
    far_edge = S.grid.x0 + S.grid.n * S.grid.cell
    for seed in range(6):
        p = _person(seed, rest=rest, fidget_rate=12.0)
        palms = _rest_palms(p)
        assert p.phase(29.0) == "rest"
        reach = np.linalg.norm(palms - p.rest_palm, axis=1)
        drift = np.sqrt(3) * p.rest_motion._drift_amp
        assert reach.max() <= p.style.fidget_amp + drift + 1e-9
        assert reach.max() > 0.01, "the resting hand fidgets"
        if rest == "lap":
            assert palms[:, 2].max() < table_z
        elif rest in ("hover", "hover_grid"):
            assert palms[:, 2].min() > p.palm_z_place + 0.03
        elif rest in ("table", "grid"):
            assert abs(p.rest_palm[2] - p.palm_z_place) < 0.02, "laid on the table"
        if rest in ("hover_grid", "grid"):
            assert all(S.grid.cell_of(x, y) is not None for x, y in palms[:, :2])
        else:
            assert palms[:, 0].min() > far_edge, "off the grid, the robot's grasps stay free"


def test_fidgets_pause_around_a_placement():
    p = _person(2, rest="table", fidget_rate=30.0)
    plan = p.plan((2, 4), 10.0, 0)
    gap = 0.3
    for f in p.rest_motion.block(1):
        assert f.t_end <= plan.t_start - gap or f.t >= plan.t_request, "a fidget under way delays the reach"
    window = np.arange(plan.t_start - gap, plan.t_done + gap, 0.01)
    assert all(np.allclose(p.rest_motion.offset(t, plan), 0.0) for t in window)


def test_families_label_each_participant_by_its_fields():
    for k in range(200):
        s = PersonStyle.draw(k)
        fam = s.families()
        assert fam["side"] == s.side and fam["rest"] == s.rest and fam["reach"] == s.profile
        assert fam["gaze"] == ("eyes" if s.head_yaw_gain < 0.5 else "head")
        assert fam["stature"] == ("short" if s.stature < anthro.SHORT_BELOW else
                                  "tall" if s.stature > anthro.TALL_ABOVE else "mid")


def test_a_draw_can_keep_to_or_avoid_a_family_and_leaves_the_rest_alone():
    for k in range(40):
        assert PersonStyle.draw(k, within={"stature": "short"}).families()["stature"] == "short"
        assert PersonStyle.draw(k, outside={"rest": ["table", "hover"]}).rest in ("lap", "holding")
        assert PersonStyle.draw(k, within={"rest": "hover_grid"}).rest == "hover_grid"
        assert PersonStyle.draw(k, within={"rest": "grid"}).rest == "grid"
        assert PersonStyle.draw(k, within={"gaze": "eyes"}).head_yaw_gain < 0.5
        a, b = PersonStyle.draw(k), PersonStyle.draw(k, p_left=0.5)
        assert (a.stature, a.rest, a.reach_s) == (b.stature, b.rest, b.reach_s)
    lefties = np.mean([PersonStyle.draw(k, p_left=0.5).side == "left" for k in range(400)])
    assert lefties == pytest.approx(0.5, abs=0.07)
    with pytest.raises(ValueError, match="family"):
        PersonStyle.draw(0, within={"hair": "red"})
    with pytest.raises(ValueError, match="no 'side'"):
        PersonStyle.draw(0, within={"side": "left"}, outside={"side": "left"})


def test_the_skewed_profile_peaks_earlier_than_minimum_jerk():
    def peak_fraction(profile):
        p = _person(5, rest="table", profile=profile, arc=0.03, path_noise=0.0)
        plan = p.plan((1, 4), 0.0, 0, force=REGULAR)
        ts = np.arange(plan.t_start, plan.t_arrive, 1 / 240)
        speed = np.linalg.norm(np.diff([p.palm_at(t) for t in ts], axis=0), axis=1)
        return (np.argmax(speed) + 0.5) / len(speed)

    skewed, minjerk = peak_fraction("skewed"), peak_fraction("minjerk")
    assert skewed < minjerk - 0.05
    assert 0.25 <= skewed <= 0.42


@pytest.mark.parametrize("bad, message", [
    ({"speed": 3}, "unknown style field"), ({"rest": "sofa"}, "style.rest must be one of"),
    ({"profile": 1}, "style.profile"), ({"side": "up"}, "style.side"), ({"p_glance_robot": 1.5}, "probability"),
    ({"stature": 3.0}, "stature must lie"), ({"upper_arm": -0.1}, "positive"), ({"fidget_amp": "big"}, "finite"),
    ({"skew_power": 0.5}, "skew_power"), ({"lean_deg": float("nan")}, "finite"), ({"fidget_rate": True}, "finite"),
])
def test_with_overrides_rejects_unknown_fields_and_invalid_values(bad, message):
    with pytest.raises(ValueError, match=message):
        PersonStyle.draw(0).with_overrides(bad)


def test_overriding_stature_scales_the_segments():
    s = PersonStyle.draw(3).with_overrides({"stature": 1.92})
    base = PersonStyle.draw(3)
    assert s.upper_arm / base.upper_arm == pytest.approx(1.92 / base.stature)


def test_the_rendered_markers_sit_on_the_skeleton_for_a_short_and_a_tall_participant():
    sim = Simulator(S, cameras=False)
    try:
        gid = {n: mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, f"marker_{n}")
               for n in ("shoulder", "elbow", "palm")}
        for k, body in enumerate((SHORT, TALL, SHORT)):
            plan = sim.start_placement((0, 1 + 3 * k), participant_seed=k, seed=k, style=body)
            for t in np.linspace(plan.t_start, plan.t_done, 5):
                sim.run_until(t)
                pose = sim.person_pose()
                sim.scene.write_person(pose, sim.person)
                mujoco.mj_forward(sim.model, sim.data)
                for name, g in gid.items():
                    np.testing.assert_allclose(sim.data.geom_xpos[g], getattr(pose, name), atol=1e-9)
                upper = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, "active_upper")
                assert sim.model.geom_size[upper, 1] == pytest.approx(sim.person.style.upper_arm / 2)
            sim.run_until(plan.t_done + 0.1)
    finally:
        sim.close()
