"""core/pacing.py: the paced replay's bookkeeping (ROS-free; times are passed in, no clock is read).

A late selection frees its slot and is still accepted; only the final drain after the last scene counts a
scene lost; the deadline follows the observed latency above a floor."""

from __future__ import annotations

import pytest

from navscore_ros.core.pacing import Pacer


def _pacer(**kw) -> Pacer:
    return Pacer(**{"max_in_flight": 2, "floor_s": 10.0, "factor": 5.0, "drain_s": 60.0, **kw})


def test_a_scene_past_the_deadline_frees_its_slot_and_its_late_selection_is_accepted():
    p = _pacer()
    p.sent("a", 0.0)
    p.sent("b", 0.0)
    assert not p.has_slot()
    assert p.expire(10.0) == []  # not past the 10 s floor yet
    assert p.expire(10.5) == [("a", 10.5), ("b", 10.5)]
    assert p.has_slot() and p.outstanding == 2 and p.lost == 0
    assert p.selected("a", 30.0) == "late"
    assert (p.late_selected, p.outstanding, p.lost) == (1, 1, 0)
    assert p.selected("a", 31.0) is None  # a duplicate is nobody's selection
    assert p.selected("other", 31.0) is None


def test_the_deadline_is_a_multiple_of_the_observed_p99_above_the_floor():
    p = _pacer(floor_s=1.0, factor=5.0)
    assert p.deadline() == 1.0  # nothing observed yet: the floor
    for i, latency in enumerate([0.1] * 50):
        p.sent(str(i), 0.0)
        assert p.selected(str(i), latency) == "in time"
    assert p.deadline() == 1.0  # 5 x 0.1 s is below the floor
    p.sent("slow", 0.0)
    assert p.selected("slow", 3.0) == "in time"  # never expired: it still held its slot
    assert p.deadline() > 5.0  # the p99 now includes 3 s: a slow machine widens the deadline
    p.sent("next", 100.0)
    assert p.expire(104.0) == []  # 4 s would have been late under the floor alone


def test_only_the_final_drain_counts_a_scene_lost():
    p = _pacer(drain_s=60.0)
    p.sent("a", 0.0)
    p.sent("b", 0.0)
    p.expire(11.0)  # both late
    assert p.selected("b", 40.0) == "late"
    assert p.drain(now=90.0, ended_at=20.0) == []  # 50 s since the last selection: keep waiting
    assert p.drain(now=100.0, ended_at=20.0) == ["a"]  # 60 s without one: a is lost
    assert (p.lost, p.late_selected, p.outstanding) == (1, 1, 0)


def test_drain_counts_from_the_end_of_the_replay_when_no_selection_came_after_it():
    p = _pacer(drain_s=5.0)
    p.sent("a", 0.0)
    assert p.drain(now=4.0, ended_at=0.0) == []
    assert p.drain(now=5.0, ended_at=0.0) == ["a"]  # a scene still in flight at the end is lost too
    assert p.drain(now=50.0, ended_at=0.0) == []  # nothing outstanding: nothing more is lost
    assert p.lost == 1


@pytest.mark.parametrize("field", ["floor_s", "factor", "drain_s"])
def test_non_positive_settings_are_refused_naming_the_field(field):
    with pytest.raises(ValueError, match=field):
        _pacer(**{field: 0.0})
