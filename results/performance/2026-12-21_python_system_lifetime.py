"""Which Python LeafSystems Drake 1.51 frees, and what frees them (session 18).

Builds three diagrams of one Python system each, drops them, collects garbage and prints
whether the system and the diagram are still alive, for: an empty system, one whose output
callback is a module function, one whose callback is its own (bound) method, and that one
with weak callbacks, each after cutting the diagram's ref-cycle peers as
diagrams/simulator_tools.release_diagram does. (Without the cut every one stays alive,
even the empty system: `builder.AddSystem(Empty())` alone is enough.) Each line: per
diagram, [the system alive, the diagram alive].

    python results/performance/2026-12-21_python_system_lifetime.py
"""
import gc, weakref, sys
from pydrake.systems.framework import LeafSystem, DiagramBuilder, Diagram
from pydrake.systems.analysis import Simulator
class Empty(LeafSystem):
    pass
class Bound(LeafSystem):
    def __init__(self):
        super().__init__(); self.DeclareVectorOutputPort("y", 1, self._calc)
    def _calc(self, c, o): o.SetFromVector([1.0])
def calc(c, o): o.SetFromVector([1.0])
class Free(LeafSystem):
    def __init__(self):
        super().__init__(); self.DeclareVectorOutputPort("y", 1, calc)
def release(d):
    for s in list(d.GetSystems()) + [d]:
        getattr(s, "__dict__", {}).pop("_pydrake_internal_ref_cycle_peers", None)
for cls in (Empty, Free, Bound):
    refs = []
    for i in range(3):
        b = DiagramBuilder(); t = b.AddSystem(cls()); d = b.Build()
        refs.append((weakref.ref(t), weakref.ref(d)))
        release(d); del b, t, d; gc.collect()
    print(cls.__name__, [[r() is not None for r in rr] for rr in refs])
def weak(method):
    ref = weakref.WeakMethod(method)
    def call(*a):
        return ref()(*a)
    return call
class Weak(LeafSystem):
    def __init__(self):
        super().__init__(); self.DeclareVectorOutputPort("y", 1, weak(self._calc)); self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(0.01, 0, weak(self._u))
    def _calc(self, c, o): o.SetFromVector([1.0])
    def _u(self, c, d): pass
for cls in (Weak,):
    refs = []
    for i in range(3):
        b = DiagramBuilder(); t = b.AddSystem(cls()); d = b.Build()
        s = Simulator(d); s.AdvanceTo(0.1)
        refs.append((weakref.ref(t), weakref.ref(d)))
        release(d); del b, t, d, s; gc.collect()
    print(cls.__name__, [[r() is not None for r in rr] for rr in refs])
