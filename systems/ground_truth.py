"""Ground-truth poses of scene bodies, for metrics and the recorder only.

Named `truth.<name>.pose` so that nothing downstream can mistake them for perception: the
policy and the demonstrator read tag poses from the detector, never these.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer
from common import signals


class TruePoses(LeafSystem):
    """Input body_poses (the plant's). Outputs truth.<name>.pose (7: x,y,z,qw,qx,qy,qz)
    for each named frame of `frames` (name -> Drake Frame of the station's plant)."""

    def __init__(self, frames: dict):
        super().__init__()
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._frames = [(int(f.body().index()), f.GetFixedPoseInBodyFrame()) for f in frames.values()]
        # all frames' poses at once, once per input: evaluating body_poses converts the
        # plant's whole list of body poses to Python, and the recorder reads every output
        self._cache = self.DeclareCacheEntry(
            description="true poses",
            value_producer=ValueProducer(allocate=AbstractValue.Make(np.zeros((len(frames), 7))).Clone,
                                         calc=lambda c, v: v.set_value(self._calc(c))),
            prerequisites_of_calc={self._poses.ticket()})
        for k, name in enumerate(frames):
            self.DeclareVectorOutputPort(
                signals.truth_pose(name), 7,
                lambda c, out, k=k: out.SetFromVector(self._cache.Eval(c)[k]),
                prerequisites_of_calc={self._cache.ticket()})

    def _calc(self, context) -> np.ndarray:
        poses = self._poses.Eval(context)
        out = np.empty((len(self._frames), 7))
        for k, (body, X_BF) in enumerate(self._frames):
            X = poses[body] @ X_BF
            out[k, :3], out[k, 3:] = X.translation(), X.rotation().ToQuaternion().wxyz()
        return out
