"""Episode control of a recorded teleoperation session (docs/architecture.md §Data flow):
the operator's start, end (save) and discard presses turned into episode events.

No file is touched here: apps/teleop_record.py watches the events (a simulator monitor)
and writes an ended episode to the dataset. An episode is the window of the recorded frames
between its start and its end; only "end" saves it.

Outputs episode.recording (1: 1 while an episode is open),
        episode.start_time (1: s, when the open or last episode started),
        episode.events (1: events so far, so a watcher sees each one once),
        episode.last_event (1: index into EVENTS of the last event, -1 before any),
        episode.last_event_time (1: s).
"""
from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

EVENTS = ("start", "end", "discard", "quit")
# state layout: the presses seen so far (one per event), then these
RECORDING, START_TIME, COUNT, LAST, LAST_TIME = range(len(EVENTS), len(EVENTS) + 5)
OUTPUTS = {"episode.recording": RECORDING, "episode.start_time": START_TIME,
           "episode.events": COUNT, "episode.last_event": LAST,
           "episode.last_event_time": LAST_TIME}


def next_event(new_presses, recording: bool):
    """The event of one tick from the presses new since the last (a count per EVENTS name),
    or None. Quit wins; end and discard need an open episode, start a closed one; a press
    that does not apply is dropped."""
    if new_presses[EVENTS.index("quit")] > 0:
        return "quit"
    if recording:
        for name in ("end", "discard"):
            if new_presses[EVENTS.index(name)] > 0:
                return name
        return None
    return "start" if new_presses[EVENTS.index("start")] > 0 else None


class EpisodeControl(LeafSystem):
    """read_presses: a callable returning {event name (EVENTS): presses so far} — the click
    counts of the Meshcat buttons and keys (apps/teleop_record.meshcat_episode_presses),
    or a synthetic script in tests. Presses made before the system exists are not events."""

    def __init__(self, read_presses, *, period: float = 0.01):
        super().__init__()
        self._read = read_presses
        x0 = np.zeros(len(EVENTS) + 5)
        x0[:len(EVENTS)] = self._presses()
        x0[LAST] = -1.0
        self._x = self.DeclareDiscreteState(BasicVector(x0))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        for name, i in OUTPUTS.items():
            self.DeclareVectorOutputPort(
                name, 1, lambda c, o, i=i: o.SetFromVector(c.get_discrete_state(self._x).value()[i:i + 1]),
                prerequisites_of_calc={self.xd_ticket()})

    def _presses(self) -> np.ndarray:
        presses = self._read()
        return np.array([float(presses.get(e, 0)) for e in EVENTS])

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._x).value().copy()
        presses = self._presses()
        event = next_event(np.maximum(presses - x[:len(EVENTS)], 0.0), x[RECORDING] > 0.5)
        x[:len(EVENTS)] = presses
        if event is not None:
            t = context.get_time()
            x[RECORDING] = 1.0 if event == "start" else 0.0
            if event == "start":
                x[START_TIME] = t
            x[COUNT] += 1
            x[LAST], x[LAST_TIME] = EVENTS.index(event), t
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)
