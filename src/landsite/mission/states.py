"""The mission's states and events, as one table, and the reasons a cell or a site was dropped.

``TRANSITIONS`` is the whole state machine: (state, event) -> state; nothing else moves a mission.
The planner flies batches: a batch of captures at one level, then a decision. Every move is logged
with the numbers that caused it, and every cell considered in a batch records why it was kept or
dropped (:class:`Reason`), which :data:`REASON_TEXT` turns into words.

>>> TRANSITIONS[State.CONFIRM, Event.SITE_DECLARED]
<State.LAND: 'land'>
>>> TRANSITIONS[State.CONFIRM, Event.BACKTRACK]
<State.DESCEND: 'descend'>
>>> sorted(s.value for s in END_STATES)
['aborted', 'collision', 'landed', 'no_site']
"""

from __future__ import annotations

import enum

from landsite.errors import InputError


class State(enum.Enum):
    """Mission states; the last four are end states."""

    SURVEY = "survey"      # the survey level over the search region (or the cells of its frontier)
    DESCEND = "descend"    # a level between the survey and the confirm level, over the best candidates
    CONFIRM = "confirm"    # the confirm level, directly above the best site, right before touchdown
    LAND = "land"          # touchdown commanded
    LANDED = "landed"
    NO_SITE = "no_site"
    ABORTED = "aborted"
    COLLISION = "collision"


class Event(enum.Enum):
    """What can happen to the mission."""

    SURVEY_NEXT = "survey_next"      # the best candidates need the survey level (cells left on its frontier)
    DESCEND_NEXT = "descend_next"    # ... a level below the one just flown
    CONFIRM_NEXT = "confirm_next"    # ... the confirm level: one capture over the best site
    BACKTRACK = "backtrack"          # the best candidates need a level above the one just flown
    SITE_DECLARED = "site_declared"  # the confirmed site's probability of a safe touchdown >= 1 - risk
    WIDEN = "widen"                  # no candidate left in the region: it grows to the next ring
    EXHAUSTED = "exhausted"          # no candidate left in the whole area
    TOUCHED_DOWN = "touched_down"
    BUDGET_SPENT = "budget_spent"    # flight time or energy over budget
    COLLIDED = "collided"            # the simulator reported a collision


END_STATES = frozenset({State.LANDED, State.NO_SITE, State.ABORTED, State.COLLISION})
ACTIVE_STATES = tuple(s for s in State if s not in END_STATES)
LEVEL_STATES = frozenset({State.SURVEY, State.DESCEND, State.CONFIRM})

_S, _E = State, Event
#: The state machine: (state, event) -> next state. Nothing else moves the mission.
TRANSITIONS: dict[tuple[State, Event], State] = {
    **{(s, _E.SURVEY_NEXT): _S.SURVEY for s in LEVEL_STATES},
    **{(s, _E.DESCEND_NEXT): _S.DESCEND for s in LEVEL_STATES},
    **{(s, _E.CONFIRM_NEXT): _S.CONFIRM for s in LEVEL_STATES},
    **{(s, _E.BACKTRACK): _S.DESCEND for s in (_S.DESCEND, _S.CONFIRM)},
    **{(s, _E.WIDEN): _S.SURVEY for s in LEVEL_STATES},
    **{(s, _E.EXHAUSTED): _S.NO_SITE for s in LEVEL_STATES},
    **{(s, _E.SITE_DECLARED): _S.LAND for s in LEVEL_STATES},
    (_S.LAND, _E.TOUCHED_DOWN): _S.LANDED,
    **{(s, _E.BUDGET_SPENT): _S.ABORTED for s in ACTIVE_STATES},
    **{(s, _E.COLLIDED): _S.COLLISION for s in ACTIVE_STATES},
}
del _S, _E


def transition(state: State, event: Event) -> State:
    """The state after ``event`` in ``state``; :class:`InputError` if the table has no such move."""
    return table_transition(TRANSITIONS, state, event)


def table_transition(table: dict, state, event):
    """The state after ``event`` in ``state`` by the (state, event) -> state ``table`` of a state
    machine (this one's, or the geometric baseline's); :class:`InputError` if it has no such move."""
    try:
        return table[state, event]
    except KeyError:
        raise InputError(f"event {event.value!r} is not possible in state {state.value!r}") from None


class Reason(enum.IntEnum):
    """Why a cell was kept or dropped in one batch (or at the site decision)."""

    NONE = 0            # not considered
    KEPT = 1            # still a candidate after the batch / in the declared site
    BELOW_TAU = 2       # Pr(K > kappa) below tau_feasible
    UNOBSERVED = 3      # planned, but no trial at this level: unknown, not "near its prior"
    BUDGET_CUT = 4      # ranked beyond what the batch's flight-time budget covers: left on the frontier
    NO_VIEWPOINT = 5    # no capture point clear of the obstacles with a line of sight to it at this level
    SITE_REJECTED = 6   # its site was confirmed but stayed below 1 - risk
    LANDED_ON = 7       # part of the site landed on
    PRIOR_TOO_LOW = 8   # not surveyed: even a success at the survey level would leave it below tau
    LOW_GAIN = 9       # only captures that would see fewer than a site's k x k required cells see it
    OUTSIDE = 10        # outside the search region (so far)


REASON_TEXT = {
    Reason.NONE: "not considered",
    Reason.KEPT: "kept",
    Reason.BELOW_TAU: "Pr(K > kappa) below tau_feasible",
    Reason.UNOBSERVED: "not observed at this level (unknown)",
    Reason.BUDGET_CUT: "ranked beyond the batch's flight-time budget: left on the frontier",
    Reason.NO_VIEWPOINT: "no capture point clear of the obstacles with a line of sight to it",
    Reason.SITE_REJECTED: "its site was confirmed but its probability stayed below 1 - risk",
    Reason.LANDED_ON: "part of the site landed on",
    Reason.PRIOR_TOO_LOW: "not surveyed: even a success at the survey level would leave it below "
                          "tau_feasible",
    Reason.LOW_GAIN: "only captures that would see fewer than a site's k x k cells see it",
    Reason.OUTSIDE: "outside the search region so far",
}
