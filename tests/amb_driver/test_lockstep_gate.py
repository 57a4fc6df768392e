"""The lockstep input gate (amb_driver.framework.lockstep_gate), without DDS: samples wait for their
inputs and go in order, a late input is let go once after its timeout and waited for again when it is
ahead, and nothing times out before an input's first message. Times are wall seconds handed in."""

from amb_driver.framework.lockstep_gate import GatedInput, LockstepGate
from amb_driver.framework.sample_inputs import SampleAlignedInput


def gate(keep_latest=False, **lockstep):
    names = {"correction": True, "excitation": False}
    return LockstepGate([GatedInput(n, SampleAlignedInput(1), lockstep.get(n, True), 1.0, from_second_sample=second)
                         for n, second in names.items()], keep_latest=keep_latest)


def samples(released):
    return [r.sample for r in released]


def test_the_first_sample_waits_only_for_what_is_published_ahead():
    g = gate()
    assert samples(g.offer(0, "y0", 0.0)) == []          # the excitation for 0 is missing
    assert g.missing(0) == ["excitation"]                 # the correction cannot exist for sample 0
    assert samples(g.put("excitation", 0, [0.1])) == [0]


def test_samples_go_in_order_as_their_inputs_arrive():
    g = gate(excitation=False)
    assert samples(g.offer(0, "y0", 0.0)) == [0]
    assert samples(g.offer(1, "y1", 0.0)) == []
    assert samples(g.offer(2, "y2", 0.0)) == []
    assert samples(g.put("correction", 2, [2.0])) == []   # 1 still waits, so 2 does too
    assert samples(g.put("correction", 1, [1.0])) == [1, 2]


def test_keep_latest_answers_only_the_newest_waiting_sample():
    g = gate(keep_latest=True, excitation=False)
    g.offer(0, "y0", 0.0)
    g.offer(1, "y1", 0.0)
    g.offer(2, "y2", 0.0)
    assert g.overtaken == 1 and g.waiting == 2


def test_a_late_input_is_let_go_once_and_waited_for_again_when_ahead():
    g = gate(excitation=False)
    g.offer(0, "y0", 0.0)
    g.put("correction", 1, [1.0])                         # the source has published: its timeout runs
    assert samples(g.offer(1, "y1", 0.0)) == [1]
    assert samples(g.offer(2, "y2", 10.0)) == []
    assert g.expire(10.9) == []                           # within its 1 s
    out = g.expire(11.0)
    assert samples(out) == [2] and out[0].late == ("correction",) and g["correction"].late == 1
    assert samples(g.offer(3, "y3", 11.0)) == [3]          # not waited for while it is behind
    g.put("correction", 5, [5.0])                          # ahead again: waited for from now on
    assert samples(g.offer(4, "y4", 12.0)) == []


def test_nothing_times_out_before_an_inputs_first_message():
    g = gate(correction=False)
    g.offer(0, "y0", 0.0)
    assert g.expire(1e6) == [] and g.waiting == 0          # the excitation source never published


def test_a_pause_holds_everything_and_its_time_does_not_count_against_a_timeout():
    g = gate(excitation=False)
    g.put("correction", 0, [0.0])                          # seen: its timeout would run
    g.pause()
    assert samples(g.offer(0, "y0", 0.0)) == []            # nothing missing, but paused
    assert g.expire(100.0) == [] and g.stale(0)            # no timeout while paused; 0 is waiting
    assert samples(g.resume(100.0)) == [0]
    assert samples(g.offer(1, "y1", 100.0)) == []           # the correction for 1 is missing
    g.pause()
    assert samples(g.resume(200.0)) == []                  # resumed at 200 s: sample 1 waits from there
    assert g.expire(200.9) == [] and samples(g.expire(201.0)) == [1]
    assert g.stale(1) and not g.stale(2)
