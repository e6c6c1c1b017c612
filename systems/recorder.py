"""The recorder: every signal of the diagram logged at the high-level rate (100 Hz).

A small set of Drake VectorLogSinks (the samples live in the simulator's context, so there is
no hidden state and nothing to reset between episodes), plus the mapping to dataset columns.
Writing goes through policies.dataset.DatasetWriter, which appends each episode
atomically, so a crash mid-episode never touches the episodes already written.
"""
from __future__ import annotations

from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.primitives import LogVectorOutput

RECORD_PERIOD = 0.01  # s (100 Hz, docs/architecture.md §Data)


class SignalRecorder:
    """Adds a logger per named signal; `frames(context)` returns {name: (T, n) arrays}."""

    def __init__(self, builder: DiagramBuilder, *, period: float = RECORD_PERIOD):
        self._builder = builder
        self._period = period
        self._loggers = {}

    def add(self, name: str, port: OutputPort) -> None:
        if name in self._loggers:
            raise ValueError(f"signal {name!r} is recorded twice")
        logger = LogVectorOutput(port, self._builder, self._period)
        logger.set_name(f"log[{name}]")
        self._loggers[name] = logger

    @property
    def names(self):
        return list(self._loggers)

    def sizes(self) -> dict:
        return {n: l.get_input_port().size() for n, l in self._loggers.items()}

    def frames(self, root_context, *, copy: bool = True) -> dict:
        """{name: (T, n) array} of every signal, and "timestamp". `copy=False` gives
        read-only views into the logs instead: no copy of a long trial's samples (a 300 s
        trial's end rule reads them every 0.5 s), valid only until the simulator advances."""
        out, lengths = {}, set()
        for name, logger in self._loggers.items():
            log = logger.FindLog(root_context)
            out[name] = log.data().T.copy() if copy else log.data().T
            lengths.add(out[name].shape[0])
            if "timestamp" not in out:
                times = log.sample_times()
                out["timestamp"] = times.copy() if copy else times
        T = min(lengths)  # every sink samples at the same instants; guard a final partial tick
        return {k: v[:T] for k, v in out.items()}
