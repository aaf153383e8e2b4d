"""Hysteresis as a pure step function: raise after k consecutive bad, clear after k consecutive good."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

__all__ = ["RuleState", "Transition", "step"]

Transition = Literal["raise", "clear"] | None


@dataclass(frozen=True)
class RuleState:
    """One rule's state for one camera: whether its alarm is active and the current bad/good runs."""

    active: bool = False
    bad_run: int = 0
    good_run: int = 0
    #: When the alarm was raised (UNIX s), while active.
    raised: float | None = None


def step(state: RuleState, bad: bool | None, raise_after: int, clear_after: int, now: float) -> tuple[RuleState, Transition]:
    """Advance ``state`` by one observation; return the new state and ``"raise"``/``"clear"``/None.

    ``bad`` None (no opinion) leaves the state as it is. A good observation resets the bad run and a bad
    one the good run, so that alternating results never raise nor clear.
    """
    if bad is None:
        return state, None
    if bad:
        state = replace(state, bad_run=state.bad_run + 1, good_run=0)
        if not state.active and state.bad_run >= raise_after:
            return replace(state, active=True, raised=now), "raise"
        return state, None
    state = replace(state, good_run=state.good_run + 1, bad_run=0)
    if state.active and state.good_run >= clear_after:
        return replace(state, active=False, raised=None), "clear"
    return state, None
