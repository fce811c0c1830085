"""Recorded sessions: what intent would receive from a participant at the table, with the truth beside it."""
import numpy as np

from shared.runtime.config import Settings
from studies.intent.sessions import SessionSet, SetSpec, generate, load_or_generate, record_session


def test_a_session_holds_rests_and_placements_in_time_order_with_frames_at_the_skeleton_rate(sessions):
    assert len(sessions) == 3 and len(sessions.cell) == 9
    for s in range(len(sessions)):
        t = sessions.t[sessions.frames(s)]
        assert np.all(np.diff(t) > 0)
        assert abs(np.median(np.diff(t)) - 1 / 30) < 1e-6
        times = sessions.times[sessions.placements(s)]
        assert np.all(np.diff(times, axis=1) > 0)  # request < start < arrive < release < done
        assert np.all(times[1:, 0] > times[:-1, 4])  # one placement after the other, a rest between
        assert t[0] < times[0, 0] and t[-1] > times[-1, 4]  # rests before the first and after the last
    assert np.all((sessions.cell >= 0) & (sessions.cell < [5, 10]))


def test_the_same_spec_records_the_same_frames():
    spec = SetSpec(participants=1, placements=1, seed=5, families={}, rest_s=(1.0, 1.5), final_rest_s=(1.0, 1.0))
    a, b = generate(spec, Settings(), progress=False), generate(spec, Settings(), progress=False)
    np.testing.assert_array_equal(a.f, b.f)
    np.testing.assert_array_equal(a.times, b.times)


def test_a_rest_only_session_has_no_placement():
    rec = record_session(Settings(), participant_seed=3, placements=[], rests=[], final_rest=2.0, sensing_seed=1)
    assert rec["times"] == [] and 55 <= len(rec["f"]) <= 61


def test_a_set_file_round_trips_and_sets_concatenate(tmp_path, sessions):
    sessions.save(tmp_path / "s.npz")
    back = SessionSet.load(tmp_path / "s.npz")
    np.testing.assert_array_equal(back.f, sessions.f)  # NaNs in the same places
    assert back.meta == sessions.meta and back.grid == sessions.grid
    both = SessionSet.concat([sessions, back])
    assert len(both) == 6 and len(both.cell) == 18
    np.testing.assert_array_equal(both.f[both.frames(4)], sessions.f[sessions.frames(1)])
    np.testing.assert_array_equal(both.placements(4), sessions.placements(1) + 9)


def test_a_named_set_is_recorded_once_then_read_from_its_cache(tmp_path):
    first = load_or_generate("tiny", Settings(), tmp_path, progress=False)
    files = list(tmp_path.iterdir())
    assert len(files) == 1
    again = load_or_generate("tiny", Settings(), tmp_path, progress=False)
    np.testing.assert_array_equal(first.f, again.f)
    assert list(tmp_path.iterdir()) == files


def test_the_head_of_a_set_is_its_first_sessions_with_their_placements(sessions):
    two = sessions.head(2)
    assert len(two) == 2 and len(two.cell) == len(sessions.placements(0)) + len(sessions.placements(1))
    np.testing.assert_array_equal(two.f, sessions.f[: sessions.offsets[2]])
    assert two.meta["families"] == sessions.meta["families"][:2]
