"""The body frame takes who sits there out of the features: posture-relative shoulder, head and elbow."""
import numpy as np
import pytest

from services.intent.body import BodyFrame, mirror_frames
from shared.contract.features import FEATURE_INDEX, FEATURE_SIZE, GROUP_SLICE


def frame(shoulder, head, elbow, palm=(0.6, 0.1, 0.05)):
    f = np.zeros(FEATURE_SIZE, np.float32)
    for name, value in (("shoulder", shoulder), ("head", head), ("elbow", elbow), ("palm", palm)):
        f[GROUP_SLICE[name]] = value
    return f, np.ones(FEATURE_SIZE, bool)


def test_a_taller_person_seated_further_back_gives_the_same_body_relative_frames():
    short, tall = BodyFrame(window_s=5.0), BodyFrame(window_s=5.0)
    offset = np.array([0.10, -0.05, 0.15])  # further back, to the side, 15 cm taller
    for k in range(60):  # two seconds at rest, then a lean
        lean = np.array([-0.1, 0.0, -0.03]) if k >= 50 else np.zeros(3)
        s = np.array([1.0, 0.2, 0.5]) + lean
        h = np.array([1.0, 0.0, 0.75]) + lean
        e = s + np.array([-0.1, 0.05, -0.25])
        a = short.step(k / 30, *frame(s, h, e))
        b = tall.step(k / 30, *frame(s + offset, h + offset, e + offset))
    for group in ("shoulder", "head", "elbow"):
        np.testing.assert_allclose(a[0][GROUP_SLICE[group]], b[0][GROUP_SLICE[group]], atol=1e-5)
    np.testing.assert_allclose(a[0][GROUP_SLICE["shoulder"]], [-0.1, 0.0, -0.03], atol=1e-5)  # the lean, not the seat
    np.testing.assert_allclose(a[0][GROUP_SLICE["elbow"]], [-0.1, 0.05, -0.25], atol=1e-5)
    assert a[0][FEATURE_INDEX["palm.x"]] == pytest.approx(0.6)  # the palm stays where it is on the table


def test_the_calibration_is_the_median_so_a_reach_does_not_move_it():
    body = BodyFrame(window_s=10.0, refresh_every=1)
    for k in range(300):
        reach = 0.2 if 100 <= k < 140 else 0.0  # a 1.3 s lean forward in a 10 s window
        body.step(k / 30, *frame([1.0 - reach, 0.2, 0.5], [1.0 - reach, 0.0, 0.75], [0.9, 0.25, 0.25]))
    np.testing.assert_allclose(body.reference("shoulder"), [1.0, 0.2, 0.5], atol=1e-6)


def test_a_missing_reference_marks_entries_invalid_never_filled_in():
    body = BodyFrame()
    f, valid = frame([1.0, 0.2, 0.5], [1.0, 0.0, 0.75], [0.9, 0.25, 0.25])
    valid[GROUP_SLICE["shoulder"]] = False
    f[GROUP_SLICE["shoulder"]] = np.nan
    out, ok = body.step(0.0, f, valid)
    for group in ("shoulder", "elbow"):  # no shoulder yet: neither its offset nor the arm's shape
        assert not ok[GROUP_SLICE[group]].any() and np.isnan(out[GROUP_SLICE[group]]).all()
    assert ok[GROUP_SLICE["head"]].all()


def test_time_going_backwards_forgets_the_person():
    body = BodyFrame()
    for k in range(30):
        body.step(10 + k / 30, *frame([1.0, 0.2, 0.5], [1.0, 0.0, 0.75], [0.9, 0.25, 0.25]))
    out, _ = body.step(0.0, *frame([1.3, 0.2, 0.6], [1.3, 0.0, 0.9], [1.2, 0.25, 0.35]))
    np.testing.assert_allclose(out[GROUP_SLICE["shoulder"]], 0.0, atol=1e-6)  # the new person is their own reference


def test_mirroring_flips_y_about_the_centre_line_and_twice_is_the_identity():
    f = np.random.default_rng(0).normal(size=(4, FEATURE_SIZE)).astype(np.float32)
    m = mirror_frames(f, y_center=0.1)
    assert m[0, FEATURE_INDEX["palm.y"]] == pytest.approx(0.2 - f[0, FEATURE_INDEX["palm.y"]])
    assert m[0, FEATURE_INDEX["psi.y"]] == pytest.approx(0.2 - f[0, FEATURE_INDEX["psi.y"]])
    assert m[0, FEATURE_INDEX["normal.y"]] == pytest.approx(-f[0, FEATURE_INDEX["normal.y"]])
    assert m[0, FEATURE_INDEX["d_palm.y"]] == pytest.approx(-f[0, FEATURE_INDEX["d_palm.y"]])
    assert m[0, FEATURE_INDEX["palm.x"]] == f[0, FEATURE_INDEX["palm.x"]]
    np.testing.assert_allclose(mirror_frames(m, 0.1), f, atol=1e-6)
