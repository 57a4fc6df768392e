"""The timeline's bookkeeping (amb_driver.framework.timeline), without DDS: which calls are due
when, in what order, and where the driver's hold moves."""

import pytest

from amb_driver.framework.timeline import NO_HOLD, ParameterAction, Timeline


class Calls:
    """Futures the test answers by hand: each call is a list [action or hold, answer or None]."""

    def __init__(self):
        self.made = []

    def call(self, action):
        self.made.append([action, None])
        return self.made[-1]

    def release(self, k):
        self.made.append([("hold", k), None])
        return self.made[-1]

    @staticmethod
    def answer(future):
        return future[1]

    def answer_all(self, outcome=(True, "")):
        for item in self.made:
            if item[1] is None:
                item[1] = outcome


def test_actions_are_grouped_by_sample_and_the_hold_is_the_first_group():
    t = Timeline([ParameterAction(500, "amb_addon", {"mode": "peak"}),
                  ParameterAction(200, "amb_addon", {"mode": "repetitive"})], driver="amb_driver")
    assert t.hold == 200
    assert t.nodes == {"amb_addon", "amb_driver"}
    assert Timeline([], driver="amb_driver").hold == NO_HOLD
    assert Timeline([], driver="amb_driver").done


def test_nothing_is_called_before_the_sample_before_is_finished():
    t = Timeline([ParameterAction(200, "amb_addon", {"mode": "repetitive"})], driver="amb_driver")
    calls = Calls()
    t.step(lambda k: False, calls.call, calls.answer, calls.release)
    assert calls.made == []


def test_a_group_is_answered_before_the_hold_moves_on():
    t = Timeline([ParameterAction(200, "amb_addon", {"mode": "repetitive"}),
                  ParameterAction(200, "amb_stabilizer", {"controller_file": "b.npz"}),
                  ParameterAction(900, "amb_addon", {"mode": "off"})], driver="amb_driver")
    calls = Calls()
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert [c[0].node for c in calls.made] == ["amb_addon", "amb_stabilizer"]  # both at once
    calls.made[0][1] = (True, "")
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert len(calls.made) == 2, "the hold moved on with a call still unanswered"
    calls.made[1][1] = (False, "unsafe")
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert calls.made[2][0] == ("hold", 900) and t.hold == 900
    assert [(r.sample, r.node, r.successful, r.reason) for r in t.results] == [
        (200, "amb_addon", True, ""), (200, "amb_stabilizer", False, "unsafe")]
    # The next group waits for the release to be answered.
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert len(calls.made) == 3
    calls.answer_all()
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert calls.made[3][0].sample == 900
    calls.answer_all()
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert calls.made[4][0] == ("hold", NO_HOLD)
    calls.answer_all()
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert t.done and len(t.results) == 3


def test_the_drivers_own_calls_go_first_and_one_by_one():
    """A refused driver action must not take the release with it, nor another driver action."""
    t = Timeline([ParameterAction(300, "amb_addon", {"mode": "peak"}),
                  ParameterAction(300, "amb_driver", {"disturbances.impulse.enabled": True}),
                  ParameterAction(300, "amb_driver", {"spin_setpoint_hz": 100.0})], driver="amb_driver")
    calls = Calls()
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert [c[0].values for c in calls.made] == [{"disturbances.impulse.enabled": True}]
    calls.answer_all((False, "refused"))
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert calls.made[1][0].values == {"spin_setpoint_hz": 100.0}
    calls.answer_all()
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert calls.made[2][0].node == "amb_addon"
    calls.answer_all()
    t.step(lambda k: True, calls.call, calls.answer, calls.release)
    assert calls.made[3][0] == ("hold", NO_HOLD)
    assert [r.successful for r in t.results] == [False, True, True]


def test_a_negative_sample_is_refused_with_the_range():
    with pytest.raises(ValueError, match="sample -1 is negative; accepted: samples >= 0"):
        Timeline([ParameterAction(-1, "amb_addon", {})], driver="amb_driver")
