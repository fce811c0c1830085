"""Camera mode: marker keypoints found in rendered RGB-D frames, deprojected into the world frame.

Frames come from our own small MuJoCo scene (tests/perception/synthetic.py) with the person's
marker geometry, so the truth is known exactly.
"""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.perception.camera import FACE_MODEL, MarkerKeypointDetector, rigid_fit
from services.perception.features import FeatureExtractor
from services.perception.config import CameraKeypointConfig, PerceptionConfig
from tests.perception.synthetic import SyntheticScene

HEAD = np.array([1.32, 0.0, 0.62])
ARM = {"palm": np.array([0.85, 0.10, 0.12]), "elbow": np.array([1.05, 0.2, 0.2]),
       "shoulder": np.array([1.25, 0.2, 0.45])}


@pytest.fixture(scope="module")
def scene():
    sc = SyntheticScene(320, 240)
    yield sc
    sc.close()


@pytest.fixture
def detector():
    return MarkerKeypointDetector(CameraKeypointConfig())


def _place(scene, arm=ARM, head=HEAD, yaw=180.0, pitch=0.0):
    for name, p in arm.items():
        scene.set_marker(name, p)
    rot = Rotation.from_euler("ZY", [yaw, pitch], degrees=True)
    scene.set_body("head", head, rot.as_quat(scalar_first=True))
    for body in ("hand", "occluder", "cube"):
        scene.hide(body)
    return rot


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_visible_keypoints_are_within_1p5_cm_and_the_head_normal_within_5_degrees(scene, detector):
    rng = np.random.default_rng(1)
    seen_head = 0
    for _ in range(25):
        arm = {k: v + rng.uniform(-0.08, 0.08, 3) for k, v in ARM.items()}
        head = HEAD + rng.uniform(-0.05, 0.05, 3)
        yaw, pitch = 180 + rng.uniform(-20, 20), rng.uniform(-5, 35)
        rot = _place(scene, arm, head, yaw, pitch)
        kp = detector.detect(scene.render("base", t=1.0))
        for name in ("palm", "elbow", "shoulder"):
            got = getattr(kp, name)
            assert got is not None, name  # nothing hides them in this scene
            assert np.linalg.norm(got - arm[name]) < 0.015, name
        if kp.head_normal is not None:
            seen_head += 1
            assert _angle_deg(kp.head_normal, rot.as_matrix()[:, 0]) < 5.0
            assert np.linalg.norm(kp.head_pos - head) < 0.015
    assert seen_head >= 20  # the face markers are visible for most head turns of +-20 deg


def test_an_occluded_keypoint_is_invalid_and_the_others_are_still_measured(scene, detector):
    _place(scene)
    cam = scene.camera_pose("base")[1][:3, 3]
    elbow = ARM["elbow"]
    scene.set_body("occluder", cam + 0.8 * (elbow - cam))  # a board between the camera and the elbow
    kp = detector.detect(scene.render("base"))
    assert kp.elbow is None
    assert kp.palm is not None and np.linalg.norm(kp.palm - ARM["palm"]) < 0.015


def test_a_marker_half_hidden_in_the_hand_is_measured_at_its_centre(scene, detector):
    _place(scene)
    scene.set_body("hand", ARM["palm"])  # the palm marker sits in the middle of the hand plate
    hits = detector.find_markers(scene.render("base"))
    assert hits["palm"] is not None and hits["palm"].visible_frac < 0.8
    assert np.linalg.norm(hits["palm"].world - ARM["palm"]) < 0.015


def test_with_one_cheek_turned_away_the_roll_free_head_pose_is_within_5_degrees(scene, detector):
    for yaw, pitch in ((125.0, 0.0), (235.0, 15.0), (130.0, 25.0)):
        rot = _place(scene, yaw=yaw, pitch=pitch)
        kp = detector.detect(scene.render("base"))
        hits = kp.extra["hits"]
        assert sum(hits[n] is None for n in ("cheek_left", "cheek_right")) == 1 and hits["nose"] is not None
        assert _angle_deg(kp.head_normal, rot.as_matrix()[:, 0]) < 5.0
        assert np.linalg.norm(kp.head_pos - HEAD) < 0.015


def test_without_enough_face_markers_there_is_no_head_pose_rather_than_a_guess(scene):
    strict = MarkerKeypointDetector(CameraKeypointConfig(head_no_roll_fallback=False))
    _place(scene, yaw=125.0)
    kp = strict.detect(scene.render("base"))
    assert kp.head_normal is None and kp.head_pos is None  # two markers, fallback off
    _place(scene, yaw=0.0)  # facing away from the camera: no face marker in view
    kp = MarkerKeypointDetector(CameraKeypointConfig()).detect(scene.render("base"))
    assert kp.head_normal is None and kp.head_pos is None
    feats = FeatureExtractor(PerceptionConfig(), 0.0).step(kp)
    assert not feats.valid[9:17].any() and np.isnan(feats.f[9:17]).all()


def test_a_person_out_of_view_gives_only_invalid_keypoints(scene, detector):
    _place(scene, arm={k: v + [0, 0, -3.0] for k, v in ARM.items()}, head=HEAD + [0, 0, -3.0])
    kp = detector.detect(scene.render("base"))
    assert all(getattr(kp, n) is None for n in ("palm", "elbow", "shoulder", "head_pos", "head_normal"))


def test_camera_keypoints_give_a_valid_gaze_point_on_the_table(scene, detector):
    rot = _place(scene, pitch=25.0)
    kp = detector.detect(scene.render("base", t=2.0))
    feats = FeatureExtractor(PerceptionConfig(), 0.0).step(kp)
    assert feats.valid[15:17].all() and feats.t == 2.0
    n = rot.as_matrix()[:, 0]
    ref = FeatureExtractor(PerceptionConfig(), 0.0).step(type(kp)(t=2.0, head_pos=HEAD, head_normal=n))
    assert np.linalg.norm(feats.f[15:17] - ref.f[15:17]) < 0.03


def test_the_rigid_fit_recovers_a_known_head_pose():
    rot = Rotation.from_euler("ZYX", [170, 20, 5], degrees=True).as_matrix()
    model = np.stack(list(FACE_MODEL.values()))
    r, t = rigid_fit(model, model @ rot.T + HEAD)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(t, HEAD, atol=1e-12)
