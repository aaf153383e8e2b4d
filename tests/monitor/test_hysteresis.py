"""The hysteresis step, by hand."""

from __future__ import annotations

from edgeagent.monitor.hysteresis import RuleState, step


def run(seq, raise_after=3, clear_after=2):
    state, out = RuleState(), []
    for t, bad in enumerate(seq):
        state, tr = step(state, bad, raise_after, clear_after, float(t))
        out.append(tr)
    return state, out


def test_raise_after_k_consecutive_bad():
    B, G = True, False
    state, out = run([B, B, G, B, B, B])
    assert out == [None, None, None, None, None, "raise"]
    assert state.active and state.raised == 5.0


def test_clear_after_k_consecutive_good_and_none_changes_nothing():
    B, G = True, False
    state, out = run([B, B, B, G, B, G, None, G])
    assert out == [None, None, "raise", None, None, None, None, "clear"]
    assert not state.active and state.raised is None


def test_alternating_never_raises():
    _, out = run([True, False] * 10, raise_after=2, clear_after=2)
    assert set(out) == {None}


def test_active_state_stays_while_bad():
    state, out = run([True] * 6, raise_after=1)
    assert out == ["raise", None, None, None, None, None] and state.bad_run == 6
