"""Fixtures shared by the test modules.

torch is imported inside the fixtures, so modules that never ask for them (the Drake tests)
do not pay torch's import time.
"""
import pytest


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for the requesting module, restored after it.

    torch is already imported, so training cannot make OpenMP wait passively: with two threads
    a busy 2-core machine slows training 10-30x; one thread keeps the timings steady. A module
    uses it with `pytestmark = pytest.mark.usefixtures("one_thread")` or by naming it.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def memq_scenario():
    """The reach scenario with its LCM on memq:// (the hardware tests: no network address)."""
    from diagrams.scenario import load_scenario

    s = load_scenario(task="reach")
    s.lcm_url = "memq://"
    return s


@pytest.fixture(scope="module")
def nominal_state(memq_scenario):
    """The robot's nominal [q; v] in the controller plant's order."""
    from diagrams.robot_plant import MakeControllerPlant, initial_robot_positions

    plant = MakeControllerPlant(memq_scenario)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, initial_robot_positions(plant, plant.GetModelInstanceByName("talos"), memq_scenario))
    return plant.GetPositionsAndVelocities(context)
