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
from common.io import read_json_object, write_atomic

STAGES_FILE = "stages.json"
# s: a running stage writes its time so far this often, so that a hard stop (SIGKILL, a
# session's end that gives no SIGTERM) loses at most this much of it
HEARTBEAT_S = 60.0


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

    def __init__(self, out: Path, *, heartbeat_s: float = HEARTBEAT_S):
        self.path = out / STAGES_FILE
        self.heartbeat_s = heartbeat_s
        self._lock = threading.RLock()   # the heartbeat and the stages' own adds write one file
        self.data = read_json_object(self.path, "study stages") if self.path.is_file() else {}
        for name, entry in self.data.items():
            if not (isinstance(entry, dict) and isinstance(entry.get("wall_s"), (int, float))
                    and not isinstance(entry.get("wall_s"), bool)):
                raise UserError(f"study stages '{self.path}': stage {name!r} is {entry!r}, expected "
                                '{"wall_s": seconds, "done": true|false} (nothing was run)')

    def run(self, name: str, fn):
        """fn(), its wall time added to the stage's; a stage stopped part way (Ctrl-C, SIGTERM,
        an error) keeps the time it ran, and one killed outright the time up to its last
        heartbeat, so a study resumed over several sessions sums them all. A stage already
        done keeps its time: a rerun only finds its work there."""
        if self.done(name):
            result = fn()
            self.add(name, 0.0, done=True)
            return result
        counted = [time.perf_counter()]   # up to when the stage's time is in the file
        stop = threading.Event()

        def flush(done: bool) -> None:
            with self._lock:
                now = time.perf_counter()
                self.add(name, now - counted[0], done=done)
                counted[0] = now

        def beat():
            while not stop.wait(self.heartbeat_s):
                flush(False)

        heart = threading.Thread(target=beat, name=f"stage heartbeat: {name}", daemon=True)
        heart.start()
        done = False
        try:
            with sigterm_as_interrupt():
                result = fn()
            done = True
        finally:
            stop.set()
            heart.join()
            flush(done)
        return result

    def done(self, name: str) -> bool:
        return bool(self.data.get(name, {}).get("done", False))

    def add(self, name: str, seconds: float, *, done: bool) -> None:
        """Adds the wall time of a stage run elsewhere (another process) and its completion."""
        with self._lock:
            entry = self.data.setdefault(name, {"wall_s": 0.0})
            entry["wall_s"] = round(entry["wall_s"] + seconds, 1)
            entry["done"] = done or entry.get("done", False)
            write_atomic(self.path, (json.dumps(self.data, indent=1) + "\n").encode())
