"""A cache value with its own scratch context of a plant, for systems whose outputs need the
plant's kinematics at their input or state (the tag detector's camera pose, SEIKO's
retargeted effector poses): computed once per change of what they depend on, and never on
the Python object, so two contexts of one system do not share scratch space."""
from __future__ import annotations

from pydrake.common.value import Value
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem, ValueProducer


class PlantScratch:
    """`plant_context` to compute in, `value` for what was computed there."""

    def __init__(self, plant: MultibodyPlant):
        self.plant = plant
        self.plant_context = plant.CreateDefaultContext()
        self.value = None

    def __deepcopy__(self, memo):  # Drake clones cache values per context: a scratch of its own
        return PlantScratch(self.plant)


def DeclarePlantScratchCache(system: LeafSystem, description: str, plant: MultibodyPlant, calc,
                             prerequisites_of_calc):
    """A cache entry of a PlantScratch; calc(context, scratch) sets scratch.value."""
    return system.DeclareCacheEntry(
        description, ValueProducer(allocate=lambda: Value[object](PlantScratch(plant)),
                                   calc=lambda context, value: calc(context, value.get_mutable_value())),
        prerequisites_of_calc=prerequisites_of_calc)
