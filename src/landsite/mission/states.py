"""The mission's states and events, as one table, and the reasons a cell was kept or dropped.

``TRANSITIONS`` is the whole state machine: (state, event) -> state; nothing else moves a mission.
Every move is logged with the numbers that caused it, and every cell considered at a stage records
why it was kept or dropped (:class:`Reason`), which :data:`REASON_TEXT` turns into words.

>>> TRANSITIONS[State.CONFIRM, Event.SITE_DECLARED]
<State.HOVER_CHECK: 'hover_check'>
>>> sorted(s.value for s in END_STATES)
['aborted', 'collision', 'landed', 'no_site']
"""

from __future__ import annotations

import enum

from landsite.errors import InputError


class State(enum.Enum):
    """Mission states; the last four are end states."""

    SURVEY = "survey"            # level 1 over the search region
    DESCEND = "descend"          # an intermediate level over the previous feasible set
    CONFIRM = "confirm"          # the confirm level over the previous feasible set
    HOVER_CHECK = "hover_check"  # hovering over a declared site, looking once more
    LAND = "land"                # touchdown commanded
    LANDED = "landed"
    NO_SITE = "no_site"
    ABORTED = "aborted"
    COLLISION = "collision"


class Event(enum.Enum):
    """What can happen to the mission."""

    FEASIBLE = "feasible"                      # a level closed, feasible set not empty; next: intermediate
    FEASIBLE_LAST = "feasible_last"            # ... and the next level is the confirm level
    SITE_DECLARED = "site_declared"            # the confirm level gave a site with score >= tau_land
    SITE_DECLARED_UNCHECKED = "site_declared_unchecked"  # the same, with the hover check turned off
    CHECK_PASSED = "check_passed"              # every cell of the site passed again
    CHECK_FAILED = "check_failed"              # a cell failed; another declared site is left
    WIDEN = "widen"                            # nothing left in this pass; the region is widened once
    EXHAUSTED = "exhausted"                    # nothing left and the region cannot be widened
    TOUCHED_DOWN = "touched_down"
    BUDGET_SPENT = "budget_spent"              # flight time or energy over budget
    COLLIDED = "collided"                      # the simulator reported a collision


END_STATES = frozenset({State.LANDED, State.NO_SITE, State.ABORTED, State.COLLISION})
ACTIVE_STATES = tuple(s for s in State if s not in END_STATES)
LEVEL_STATES = frozenset({State.SURVEY, State.DESCEND, State.CONFIRM})

_S, _E = State, Event
#: The state machine: (state, event) -> next state. Nothing else moves the mission.
TRANSITIONS: dict[tuple[State, Event], State] = {
    (_S.SURVEY, _E.FEASIBLE): _S.DESCEND,
    (_S.SURVEY, _E.FEASIBLE_LAST): _S.CONFIRM,
    (_S.DESCEND, _E.FEASIBLE): _S.DESCEND,
    (_S.DESCEND, _E.FEASIBLE_LAST): _S.CONFIRM,
    (_S.CONFIRM, _E.SITE_DECLARED): _S.HOVER_CHECK,
    (_S.CONFIRM, _E.SITE_DECLARED_UNCHECKED): _S.LAND,
    (_S.HOVER_CHECK, _E.CHECK_PASSED): _S.LAND,
    (_S.HOVER_CHECK, _E.CHECK_FAILED): _S.HOVER_CHECK,
    (_S.LAND, _E.TOUCHED_DOWN): _S.LANDED,
    **{(s, _E.WIDEN): _S.SURVEY for s in (_S.SURVEY, _S.DESCEND, _S.CONFIRM, _S.HOVER_CHECK)},
    **{(s, _E.EXHAUSTED): _S.NO_SITE for s in (_S.SURVEY, _S.DESCEND, _S.CONFIRM, _S.HOVER_CHECK)},
    **{(s, _E.BUDGET_SPENT): _S.ABORTED for s in ACTIVE_STATES},
    **{(s, _E.COLLIDED): _S.COLLISION for s in ACTIVE_STATES},
}
del _S, _E


def transition(state: State, event: Event) -> State:
    """The state after ``event`` in ``state``; :class:`InputError` if the table has no such move."""
    try:
        return TRANSITIONS[state, event]
    except KeyError:
        raise InputError(f"event {event.value!r} is not possible in state {state.value!r}") from None


class Reason(enum.IntEnum):
    """Why a cell was kept or dropped at one stage (one level, or the site choice, of one pass)."""

    NONE = 0           # not a candidate at this stage
    KEPT = 1           # in the feasible set (levels) / confirmed at the confirm level / in a declared site
    BELOW_TAU = 2      # Pr(K > kappa) < tau_feasible
    UNOBSERVED = 3     # planned, but no trial at this level: unknown, not "near its prior"
    NO_BLOCK = 4       # feasible, but in no k x k block of feasible cells
    BUDGET_CUT = 5     # ranked beyond what the level's flight-time budget covers
    NO_VIEWPOINT = 6   # no capture point clear of the prior obstacles sees it at this level (DSM)
    FAILED_TRIAL = 7   # its trial at the confirm level failed
    SITE_BELOW_TAU = 8  # confirmed, but every site containing it scores below tau_land
    FAILED_CHECK = 9   # failed (or was not seen by) the hover check of a declared site
    LANDED_ON = 10     # part of the site landed on
    PRIOR_TOO_LOW = 11  # not surveyed: even a success at level 1 would leave it below tau_feasible
    LOW_GAIN = 12      # only captures that would see fewer than k x k required cells see it


REASON_TEXT = {
    Reason.NONE: "not a candidate",
    Reason.KEPT: "kept",
    Reason.BELOW_TAU: "Pr(K > kappa) below tau_feasible",
    Reason.UNOBSERVED: "not observed at this level (unknown)",
    Reason.NO_BLOCK: "in no k x k block of feasible cells",
    Reason.BUDGET_CUT: "ranked beyond the level's flight-time budget",
    Reason.NO_VIEWPOINT: "no capture point clear of the prior obstacles with a line of sight to it",
    Reason.FAILED_TRIAL: "its trial at the confirm level failed",
    Reason.SITE_BELOW_TAU: "every site containing it scores below tau_land",
    Reason.FAILED_CHECK: "failed the hover check",
    Reason.LANDED_ON: "part of the site landed on",
    Reason.PRIOR_TOO_LOW: "not surveyed: even a success at level 1 would leave it below tau_feasible",
    Reason.LOW_GAIN: "only captures that would see fewer than a site's k x k cells see it",
}
