"""Downstream of perception nothing reads the simulator's truth.

The intent model and the planner see the person only as perception measured them
(`perception/human/keypoints`, `perception/features`), the cube only as perception detected it, and
the arm through the robot's own sensors (`robot/state`, what any robot driver publishes). The
registry says what each service reads; the stack test (tests/foundation/test_stack.py, the keys
each running service really declared) keeps the registry honest about what they subscribe.
"""
import msgspec
import numpy as np

from shared.contract import messages as m
from shared.contract.registry import reads, stream

TRUTH_FIELDS = {"placement_id", "side", "holding"}  # what the simulator knows and no sensor measures


def test_intent_and_the_planner_read_no_simulator_key():
    for name in ("intent", "planner"):
        assert [s.key for s in reads(name) if s.key.startswith("sim/")] == [], name


def test_the_planner_knows_the_person_from_perceptions_keypoints_not_the_true_skeleton():
    keypoints = stream("keypoints")
    assert keypoints.writer == "perception" and "planner" in keypoints.readers
    assert "planner" not in stream("skeleton").readers


def test_of_what_the_simulator_writes_the_planner_reads_only_the_robots_own_state_and_trial_events():
    from_sim = {s.key for s in reads("planner") if s.writer == "robot_sim"}
    assert from_sim == {"robot/state", "trial/events"}


def test_the_person_as_perception_reports_them_carries_no_simulator_truth():
    assert not TRUTH_FIELDS & {f.name for f in msgspec.structs.fields(m.HumanKeypoints)}


def test_perception_passes_on_no_placement_id_of_the_skeleton_it_senses():
    from services.perception.pipeline import PerceptionCore
    from shared.runtime.config import Settings

    quiet = {"keypoint_noise_m": 0.0, "head_noise_deg": 0.0, "dropout_prob": 0.0, "frame_drop_prob": 0.0,
             "swap_prob": 0.0, "latency_s": 0.0}
    core = PerceptionCore(Settings(perception={"sensing": quiet}))
    sk = m.HumanSkeleton(t=1.0, palm=np.array([0.9, 0.1, 0.2]), elbow=np.array([1.1, 0.15, 0.3]),
                         shoulder=np.array([1.3, 0.2, 0.5]), head_pos=np.array([1.35, 0.0, 0.6]),
                         head_quat=np.array([0.0, 0.0, 0.0, 1.0]), placement_id=5)
    out = core.perceive_skeleton(sk)
    assert "placement_id" not in out.features.__struct_fields__
    np.testing.assert_allclose(out.keypoints.palm, sk.palm)
