"""Memory kept per reach trial loop built, simulated 0.1 s and dropped in one process, with and
without release_diagram (session 18): resident MB, whether the diagram is still alive, the
count of objects the garbage collector tracks.

    python results/performance/2026-12-21_release_loop.py keep|release
"""
import gc, os, sys, weakref
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, LeafSystem
from diagrams import evaluate as E
def rss_mb(): return int(open("/proc/self/statm").read().split()[1]) * 4096 / 1e6
def systems(d):
    for s in d.GetSystems():
        yield s
        if isinstance(s, Diagram): yield from systems(s)
from diagrams.simulator_tools import release_diagram as release
mode = sys.argv[1]
E._policy("models/policies/reach_flow", None)
for i in range(6):
    loop = E.trial_loop(task="reach", policy="models/policies/reach_flow", sampler=None, distribution="in", seed=500 + i, horizon=20.0)
    sim = Simulator(loop.diagram); sim.AdvanceTo(0.1)
    r = weakref.ref(loop.diagram)
    del sim
    if mode == "release": release(loop.diagram)
    del loop; gc.collect()
    print(i, "rss MB", round(rss_mb()), "diagram alive", r() is not None, "gc objects", len(gc.get_objects()), flush=True)
