"""The simulated world's scripted disturbances (scenario.disturbances): who pulls a closed
drawer open again in the dishwasher's disturbance trial (systems/drawer_disturbance.py)."""
from __future__ import annotations

from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from common import random_streams
from common.errors import UserError
from diagrams.scenario import Scenario
from systems.drawer_disturbance import DrawerDisturbance


def _slide(plant: MultibodyPlant, scoped: str):
    model, _, name = scoped.rpartition("::")
    if not plant.HasModelInstanceNamed(model) or \
            not plant.HasJointNamed(name, plant.GetModelInstanceByName(model)):
        raise UserError(f"disturbances: no joint {scoped!r} in the scene (expected a drawer's "
                        "slide joint, 'model::joint')")
    joint = plant.GetJointByName(name, plant.GetModelInstanceByName(model))
    if joint.num_positions() != 1:
        raise UserError(f"disturbances: joint {scoped!r} is not a one-coordinate slide")
    return joint


def ApplyDisturbances(scenario: Scenario, builder: DiagramBuilder, plant: MultibodyPlant) -> None:
    """Adds the scenario's drawer pulls, acting on the plant's applied generalized forces; a
    pull with `after_closed_max_s` waits a time, and one with `reopen_to_min` reopens to an
    opening, drawn from the episode's disturbance stream."""
    if not scenario.disturbances:
        return
    rng = random_streams.generator(scenario.random_seed, random_streams.DISTURBANCE)
    pulls = []
    for d in scenario.disturbances:
        joint = _slide(plant, d.joint)
        wait = d.after_closed_s if d.after_closed_max_s is None else float(rng.uniform(d.after_closed_s, d.after_closed_max_s))
        # drawn after the wait, so that a wait-only range draws the waits it always drew
        opening = d.reopen_to if d.reopen_to_min is None else float(rng.uniform(d.reopen_to_min, d.reopen_to))
        pulls.append({"q": joint.position_start(), "v": joint.velocity_start(),
                      "closed_below": d.closed_below, "after_closed_s": wait,
                      "reopen_to": opening, "duration_s": d.duration_s, "max_force": d.max_force})
    pull = builder.AddNamedSystem("drawer_disturbance", DrawerDisturbance(
        num_positions=plant.num_positions(), num_velocities=plant.num_velocities(), pulls=pulls))
    builder.Connect(plant.get_state_output_port(), pull.GetInputPort("plant.state"))
    builder.Connect(pull.GetOutputPort("applied_generalized_force"),
                    plant.get_applied_generalized_force_input_port())
    builder.ExportOutput(pull.GetOutputPort("disturbance.pull_started"), "sim.disturbance_pull_started")
