"""Ground-truth poses of scene bodies, for metrics and the recorder only.

Named `truth.<name>.pose` so that nothing downstream can mistake them for perception: the
policy and the demonstrator read tag poses from the detector, never these.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


class TruePoses(LeafSystem):
    """Input body_poses (the plant's). Outputs truth.<name>.pose (7: x,y,z,qw,qx,qy,qz)
    for each named frame of `frames` (name -> Drake Frame of the station's plant)."""

    def __init__(self, frames: dict):
        super().__init__()
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        for name, frame in frames.items():
            body, X_BF = int(frame.body().index()), frame.GetFixedPoseInBodyFrame()
            self.DeclareVectorOutputPort(
                f"truth.{name}.pose", 7,
                lambda c, out, b=body, X=X_BF: out.SetFromVector(self._calc(c, b, X)))

    def _calc(self, context, body, X_BF):
        X = self._poses.Eval(context)[body] @ X_BF
        return np.r_[X.translation(), X.rotation().ToQuaternion().wxyz()]
