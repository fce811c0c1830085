"""The feature vector: layout, psi (the gaze-table intersection), validity and velocities."""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.perception.features import TABLE_NORMAL, FeatureExtractor, Keypoints, gaze_table_intersection, tilt_down
from shared.workcell.geometry import x_axis
from shared.contract.features import FEATURE_INDEX, FEATURE_NAMES, FEATURE_SIZE, GROUP_SLICE, LAYOUT_VERSION, VELOCITY_SLICE
from shared.runtime.config import Settings
from services.perception.config import PerceptionConfig
from shared.contract.messages import Features, HumanKeypoints


def _kp(t, palm=(0.9, 0.1, 0.2), head=(1.3, 0.0, 0.5), normal=(-1.0, 0.0, 0.0), **kw):
    return Keypoints(t=t, palm=None if palm is None else np.array(palm, float),
                     elbow=np.array([1.1, 0.15, 0.3]), shoulder=np.array([1.3, 0.2, 0.5]),
                     head_pos=None if head is None else np.array(head, float),
                     head_normal=None if normal is None else np.array(normal, float), **kw)


def test_the_layout_is_34_named_entries_positions_then_velocities():
    assert FEATURE_SIZE == 34 == len(FEATURE_NAMES) and LAYOUT_VERSION == 1
    assert FEATURE_NAMES[:3] == ("palm.x", "palm.y", "palm.z")
    assert FEATURE_INDEX["psi.x"] == 15 and FEATURE_INDEX["psi.y"] == 16
    assert FEATURE_INDEX["d_palm.x"] == 17 and FEATURE_INDEX["d_psi.y"] == 33
    for g, s in GROUP_SLICE.items():
        assert [FEATURE_NAMES[k] for k in range(*VELOCITY_SLICE[g].indices(FEATURE_SIZE))] == \
            ["d_" + FEATURE_NAMES[k] for k in range(*s.indices(FEATURE_SIZE))]


@pytest.mark.parametrize("elev_deg,azim_deg,table_z", [(0, 180, 0.0), (-10, 160, 0.0), (10, 200, 0.75),
                                                       (-40, 135, -0.1), (18, 180, 0.3)])
def test_psi_matches_the_analytic_intersection_for_known_head_poses(elev_deg, azim_deg, table_z):
    h = np.array([1.3, 0.05, table_z + 0.45])
    e, a = math.radians(elev_deg), math.radians(azim_deg)
    normal = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    cfg = PerceptionConfig(gaze_tilt_deg=30.0)
    feats = FeatureExtractor(cfg, table_z).step(_kp(0.0, head=h, normal=normal))
    down = math.radians(30.0) - e  # the gaze's angle below the horizontal
    reach = (h[2] - table_z) / math.tan(down)
    want = h[:2] + reach * np.array([math.cos(a), math.sin(a)])
    np.testing.assert_allclose(feats.f[15:17], want, atol=1e-5)
    assert feats.valid[15:17].all()


def test_the_tilt_equals_the_papers_rotation_about_the_head_y_axis_for_an_unrolled_head():
    for yaw, pitch in [(180, 0), (150, 10), (210, -20), (170, 35)]:
        rot = Rotation.from_euler("ZY", [yaw, pitch], degrees=True)  # no roll: the head y stays level
        g_paper = (rot * Rotation.from_euler("y", 30, degrees=True)).as_matrix()[:, 0]
        n = x_axis(rot.as_quat(scalar_first=True))
        np.testing.assert_allclose(tilt_down(n, 30.0), g_paper, atol=1e-12)


def test_the_head_normal_is_the_x_axis_of_the_head_quaternion():
    q = Rotation.from_euler("z", 180, degrees=True).as_quat(scalar_first=True)  # facing -x
    np.testing.assert_allclose(x_axis(q), [-1, 0, 0], atol=1e-12)


def test_a_gaze_parallel_to_the_table_gives_an_invalid_psi_not_a_division_by_zero():
    h, p = np.array([1.3, 0.0, 0.5]), np.zeros(3)
    assert gaze_table_intersection(h, np.array([-1.0, 0, 0]), TABLE_NORMAL, p) is None
    assert gaze_table_intersection(h, np.array([-1.0, 0, 1e-14]), TABLE_NORMAL, p) is None
    # a head normal 30 deg up becomes a horizontal gaze after the tilt
    up30 = np.array([-math.cos(math.radians(30)), 0.0, math.sin(math.radians(30))])
    with np.errstate(all="raise"):
        feats = FeatureExtractor(PerceptionConfig(), 0.0).step(_kp(0.0, normal=up30))
    assert not feats.valid[15:17].any() and np.isnan(feats.f[15:17]).all()
    assert feats.valid[GROUP_SLICE["normal"]].all()  # the normal itself is still a valid measurement


def test_a_gaze_away_from_the_table_or_from_below_it_is_invalid():
    p = np.zeros(3)
    assert gaze_table_intersection(np.array([1.3, 0, 0.5]), np.array([-1.0, 0, 0.5]), TABLE_NORMAL, p) is None
    assert gaze_table_intersection(np.array([1.3, 0, -0.2]), np.array([-1.0, 0, -0.5]), TABLE_NORMAL, p) is None
    far = gaze_table_intersection(np.array([1.3, 0, 0.5]), np.array([-1.0, 0, -0.05]), TABLE_NORMAL, p,
                                  max_range_m=5.0)
    assert far is None  # hits the plane ~10 m away: nowhere near the table


def test_a_missing_keypoint_is_nan_and_invalid_never_filled_in():
    fx = FeatureExtractor(PerceptionConfig(), 0.0)
    feats = fx.step(_kp(0.0, palm=None, head=None))
    for g in ("palm", "head", "psi"):
        assert not feats.valid[GROUP_SLICE[g]].any() and np.isnan(feats.f[GROUP_SLICE[g]]).all()
    assert feats.valid[GROUP_SLICE["elbow"]].all() and feats.valid[GROUP_SLICE["normal"]].all()
    assert not feats.valid[17:].any()  # one frame: no velocity yet
    back = Features.decode(feats.encode())
    np.testing.assert_array_equal(back.valid, feats.valid)


def test_velocities_are_exact_for_linear_motion_despite_dropped_frames_and_uneven_times():
    rng = np.random.default_rng(3)
    fx = FeatureExtractor(PerceptionConfig(vel_window_s=0.2), 0.0)
    v = np.array([-0.4, 0.25, -0.1])
    t, feats = 0.0, None
    for k in range(40):
        t += rng.choice([1 / 30, 2 / 30, 1 / 60])  # dropped frames and jitter
        palm = None if k % 7 == 3 else np.array([1.0, 0.0, 0.3]) + v * t
        feats = fx.step(_kp(t, palm=palm))
    np.testing.assert_allclose(feats.f[VELOCITY_SLICE["palm"]], v, atol=1e-5)
    np.testing.assert_allclose(feats.f[VELOCITY_SLICE["elbow"]], 0.0, atol=1e-6)


def test_velocities_filter_keypoint_noise():
    rng = np.random.default_rng(0)
    fx = FeatureExtractor(PerceptionConfig(vel_window_s=0.2), 0.0)
    errs = []
    for k in range(300):
        t = k / 30
        feats = fx.step(_kp(t, palm=np.array([1.0, 0.0, 0.3]) + 0.3 * t + rng.normal(0, 0.01, 3)))
        if k > 10:
            errs.append(feats.f[VELOCITY_SLICE["palm"]] - 0.3)
    raw_noise = 0.01 * math.sqrt(2) * 30  # a plain frame difference: 0.42 m/s
    assert np.std(errs) < 0.3 * raw_noise


def test_a_velocity_needs_recent_samples_and_becomes_invalid_after_a_gap():
    fx = FeatureExtractor(PerceptionConfig(vel_window_s=0.2, vel_min_samples=3), 0.0)
    for k in range(10):
        feats = fx.step(_kp(k / 30))
    assert feats.valid[VELOCITY_SLICE["palm"]].all()
    feats = fx.step(_kp(2.0))  # a one-second gap: the old samples are out of the window
    assert not feats.valid[VELOCITY_SLICE["palm"]].any()
    assert feats.valid[GROUP_SLICE["palm"]].all()


def test_time_going_back_starts_the_velocity_history_afresh():
    fx = FeatureExtractor(PerceptionConfig(), 0.0)
    for k in range(10):
        fx.step(_kp(5.0 + k / 30, palm=(1.0 + k, 0, 0)))
    feats = fx.step(_kp(0.0))
    assert not feats.valid[17:].any()


def test_features_are_stamped_with_the_given_input_time_and_carry_the_layout():
    fx = FeatureExtractor.from_settings(Settings())
    feats = fx.step(_kp(1.0, frame=7), stamp=1.033)
    assert feats.t == 1.033 and feats.layout == LAYOUT_VERSION and feats.frame == 7
    assert "placement_id" not in feats.__struct_fields__  # perception measures; it knows no placement
    assert feats.f.dtype == np.float32 and feats.f.shape == (FEATURE_SIZE,)


def test_the_keypoints_message_is_the_measurement_with_nan_and_invalid_where_not_measured():
    kp = _kp(1.5, palm=None, normal=(-2.0, 0.0, 0.0), frame=3).message()
    assert kp.t == 1.5 and kp.frame == 3
    assert kp.valid.tolist() == [False, True, True, True, True]
    assert np.isnan(kp.palm).all() and kp.point("palm") is None
    np.testing.assert_allclose(kp.point("elbow"), [1.1, 0.15, 0.3])
    np.testing.assert_allclose(kp.head_normal, [-1.0, 0.0, 0.0])  # unit length
    assert HumanKeypoints.decode(kp.encode()).valid.tolist() == kp.valid.tolist()
    bad = _kp(1.5, head=(np.inf, 0.0, 0.0)).message()
    assert not bad.valid[3]  # a non-finite measurement is not measured


def test_the_two_cues_of_the_paper_split_the_position_groups_between_them():
    from shared.contract.features import CUES, GROUPS

    gesture, gaze = CUES["gesture"], CUES["gaze"]
    assert not set(gesture) & set(gaze) and sorted(gesture + gaze) == sorted(g for g, _ in GROUPS)
