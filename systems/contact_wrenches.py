"""Measured contact wrench of each effector, from the plant's contact results.

In simulation this stands in for the robot's force-torque sensors: the SEIKO controller's
force feedback, the recorder and the metrics read the same `<effector>.wrench_measured` ports.
"""
from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults, MultibodyPlant
from pydrake.systems.framework import LeafSystem, ValueProducer

from common import signals
from systems.robot_model import EFFECTORS

# Collision geometry of each effector in the derived model (tools/derive_talos.py).
EFFECTOR_GEOMETRY = {
    "left_foot": "left_sole",
    "right_foot": "right_sole",
    "left_hand": "left_hand_box",
    "right_hand": "right_hand_ball",
}


class EffectorContactWrenches(LeafSystem):
    """Inputs: contact_results, body_poses. Outputs: <effector>.wrench_measured, 6-D each:
    [torque, force] applied by the world on the robot, about the effector frame's origin,
    expressed in the world frame."""

    def __init__(self, plant: MultibodyPlant, scene_graph, robot):
        super().__init__()
        inspector = scene_graph.model_inspector()
        self._effectors = list(EFFECTORS)
        self._geometry_to_effector = {}
        self._frames = []
        for k, eff in enumerate(self._effectors):
            frame = plant.GetFrameByName(EFFECTORS[eff][0], robot)
            # the frame's pose in its body, as a transform: X_WB @ X_BF is one pybind call, where
            # RigidTransform.multiply(point) goes through a Python shape wrapper (~2x slower)
            self._frames.append((int(frame.body().index()), RigidTransform(frame.GetFixedPoseInBodyFrame().translation())))
            for gid in plant.GetCollisionGeometriesForBody(frame.body()):
                if inspector.GetName(gid).split("::")[-1] == EFFECTOR_GEOMETRY[eff]:
                    self._geometry_to_effector[gid] = k
        missing = set(range(len(self._effectors))) - set(self._geometry_to_effector.values())
        if missing:
            raise ValueError(f"no collision geometry for effectors {[self._effectors[k] for k in missing]}")
        self._contact_port = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self._poses_port = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        model_value = AbstractValue.Make(np.zeros((len(self._effectors), 6)))
        self._cache = self.DeclareCacheEntry(
            description="wrenches",
            value_producer=ValueProducer(
                allocate=model_value.Clone,
                calc=lambda context, value: value.set_value(self._calc(context))),
            prerequisites_of_calc={self.all_input_ports_ticket()})
        for k, eff in enumerate(self._effectors):
            self.DeclareVectorOutputPort(
                signals.wrench_measured(eff), 6,
                lambda context, out, k=k: out.SetFromVector(self._cache.Eval(context)[k]),
                prerequisites_of_calc={self._cache.ticket()})

    def _calc(self, context) -> np.ndarray:
        results: ContactResults = self._contact_port.Eval(context)
        poses = self._poses_port.Eval(context)
        # plain floats: a few contacts of 3-vectors a tick, where numpy's per-call overhead
        # would be most of the cost
        wrenches = [[0.0] * 6 for _ in self._effectors]
        origins = {}  # of the effectors in contact only

        def add(gid, sign, torque_C, force, p_C):
            k = self._geometry_to_effector.get(gid)
            if k is None:
                return
            if k not in origins:
                b, X_BF = self._frames[k]
                origins[k] = (poses[b] @ X_BF).translation().tolist()
            o, w = origins[k], wrenches[k]
            fx, fy, fz = (sign * f for f in force)
            rx, ry, rz = p_C[0] - o[0], p_C[1] - o[1], p_C[2] - o[2]
            w[0] += sign * torque_C[0] + ry * fz - rz * fy
            w[1] += sign * torque_C[1] + rz * fx - rx * fz
            w[2] += sign * torque_C[2] + rx * fy - ry * fx
            w[3] += fx
            w[4] += fy
            w[5] += fz

        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            F = info.F_Ac_W()  # on the body of geometry M, at the surface centroid
            p_C, tau, f = surface.centroid().tolist(), F.rotational().tolist(), F.translational().tolist()
            add(surface.id_M(), 1.0, tau, f, p_C)
            add(surface.id_N(), -1.0, tau, f, p_C)
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            f_B = info.contact_force().tolist()  # on body B
            pp = info.point_pair()
            p_C = info.contact_point().tolist()
            add(pp.id_B, 1.0, (0.0, 0.0, 0.0), f_B, p_C)
            add(pp.id_A, -1.0, (0.0, 0.0, 0.0), f_B, p_C)
        return np.array(wrenches)
