"""The stages of a study (collect, train, evaluate), each one's wall time and completion kept
in DIR/stages.json across reruns: what `run.py experiment` and its budget curves (apps/budget.py)
resume from and report."""
from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from pathlib import Path

from common.errors import UserError
from common.io import read_json_object

STAGES_FILE = "stages.json"


@contextlib.contextmanager
def sigterm_as_interrupt():
    """SIGTERM (`kill PID`, a session's end) stops a stage as Ctrl-C does, so that its time
    is kept: a study started in the background never sees Ctrl-C (the shell makes
    background jobs ignore SIGINT)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class Stages:
    """Wall time and completion of each stage, kept in DIR/stages.json across reruns."""

    def __init__(self, out: Path):
        self.path = out / STAGES_FILE
        self.data = read_json_object(self.path, "study stages") if self.path.is_file() else {}
        for name, entry in self.data.items():
            if not (isinstance(entry, dict) and isinstance(entry.get("wall_s"), (int, float))
                    and not isinstance(entry.get("wall_s"), bool)):
                raise UserError(f"study stages '{self.path}': stage {name!r} is {entry!r}, expected "
                                '{"wall_s": seconds, "done": true|false} (nothing was run)')

    def run(self, name: str, fn):
        """fn(), its wall time added to the stage's; a stage stopped part way (Ctrl-C, an
        error) keeps the time it ran, so a study resumed over several sessions sums them all.
        A stage already done keeps its time: a rerun only finds its work there."""
        was_done = self.done(name)
        t0, done = time.perf_counter(), False
        try:
            with sigterm_as_interrupt():
                result = fn()
            done = True
        finally:
            self.add(name, 0.0 if was_done else time.perf_counter() - t0, done=done)
        return result

    def done(self, name: str) -> bool:
        return bool(self.data.get(name, {}).get("done", False))

    def add(self, name: str, seconds: float, *, done: bool) -> None:
        """Adds the wall time of a stage run elsewhere (another process) and its completion."""
        entry = self.data.setdefault(name, {"wall_s": 0.0})
        entry["wall_s"] = round(entry["wall_s"] + seconds, 1)
        entry["done"] = done or entry.get("done", False)
        self.path.write_text(json.dumps(self.data, indent=1) + "\n")
