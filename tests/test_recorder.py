"""The recorder's frames: copies by default, read-only views on request (the end rule's)."""
import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from systems.recorder import SignalRecorder


def _recorded(seconds: float):
    builder = DiagramBuilder()
    recorder = SignalRecorder(builder)
    for name, value in (("a", [1.0, 2.0]), ("b", [3.0])):
        src = builder.AddSystem(ConstantVectorSource(np.array(value)))
        recorder.add(name, src.get_output_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(seconds)
    return recorder, simulator


def test_views_equal_copies_and_cannot_be_written():
    recorder, simulator = _recorded(0.1)
    root = simulator.get_context()
    copies, views = recorder.frames(root), recorder.frames(root, copy=False)
    assert set(copies) == set(views) == {"a", "b", "timestamp"}
    for k in copies:
        np.testing.assert_array_equal(copies[k], views[k])
    assert copies["a"].shape == (11, 2) and copies["b"].shape == (11, 1)
    assert copies["a"].flags.writeable and not views["a"].flags.writeable
    copies["a"][0, 0] = -1.0   # a copy is the caller's own
    assert recorder.frames(root)["a"][0, 0] == 1.0
