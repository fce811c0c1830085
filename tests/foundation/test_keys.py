"""Every key is built from the workcell name under handover/<workcell>/."""
import pytest

from shared.contract.keys import Keys


def test_keys_are_prefixed_by_the_workcell():
    k = Keys("cell7")
    for key in (k.clock, k.robot_state, k.skeleton, k.camera("base"), k.objects, k.features,
                k.object_detection, k.heatmap, k.trajectory, k.planner_status, k.trial_events,
                k.sim_reset, k.sim_placement, k.planner_mode, k.alive("planner"), k.heartbeat("intent")):
        assert key.startswith("handover/cell7/")
        assert "@" not in key and "*" not in key


def test_two_workcells_never_share_a_key():
    a, b = Keys("a"), Keys("b")
    assert a.robot_state != b.robot_state and a.all != b.all


def test_invalid_chunks_are_refused():
    with pytest.raises(ValueError):
        Keys("wc0").camera("@verbatim")
    with pytest.raises(ValueError):
        Keys("wc0").camera("a*")
