"""The run's states and the transitions between them (docs/architecture.md §1, "Running").

::

    preparing ─► homing ─► running ⇄ paused
        │           │       │  ▲ │
        │           │       ▼  │ └─► completed
        │           │      homing (re-homing after lost steps)
        └───────────┴───────┴──────► stopping ─► aborted
      any non-final state ─► failed (a bug: recorded, then raised)

``completed``, ``aborted`` and ``failed`` are final; the run log's ``status`` column holds
the final state's value (``running`` while the run is live). A transition the table does not
hold is a bug in the engine: :class:`IllegalTransition`.
"""
from __future__ import annotations

import enum


class RunState(str, enum.Enum):
    PREPARING = "preparing"
    HOMING = "homing"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPING = "stopping"
    COMPLETED = "completed"
    ABORTED = "aborted"
    FAILED = "failed"

    @property
    def final(self) -> bool:
        return self in FINAL

    def __str__(self) -> str:
        return self.value


S = RunState
FINAL = frozenset({S.COMPLETED, S.ABORTED, S.FAILED})

TRANSITIONS: dict[RunState, frozenset[RunState]] = {
    S.PREPARING: frozenset({S.HOMING, S.RUNNING, S.STOPPING, S.FAILED}),
    S.HOMING: frozenset({S.RUNNING, S.STOPPING, S.FAILED}),
    S.RUNNING: frozenset({S.PAUSED, S.HOMING, S.STOPPING, S.COMPLETED, S.FAILED}),
    S.PAUSED: frozenset({S.RUNNING, S.STOPPING, S.FAILED}),
    S.STOPPING: frozenset({S.ABORTED, S.FAILED}),
    S.COMPLETED: frozenset(),
    S.ABORTED: frozenset(),
    S.FAILED: frozenset(),
}


class IllegalTransition(RuntimeError):
    """The engine asked for a transition the table does not hold: a bug, never an input."""


def check_transition(old: RunState, new: RunState) -> None:
    """Raise :class:`IllegalTransition` unless ``old → new`` is in :data:`TRANSITIONS`."""
    if new not in TRANSITIONS[old]:
        raise IllegalTransition(f"run state {old.value} -> {new.value} is not a transition "
                                f"of the run (from {old.value}: "
                                f"{', '.join(sorted(s.value for s in TRANSITIONS[old])) or 'none, final'})")
