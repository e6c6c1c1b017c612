"""The robot side guards itself (systems/command_receiver.CommandReceiver, docs/hardware.md
§Safety): the simulated driver on memq://, a real Simulator of it, commanded by a test
controller on the same LCM; and a dead driver is reported."""
import logging

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

import run
from apps.hardware import DriverDied, Listener, spawn_driver, wait_for_first_messages
from diagrams.hardware_station import command_limits
from diagrams.robot_driver import MakeRobotDriver
from systems.lcm_robot_interface import encode_command, encode_named
from systems.command_receiver import DRIVER_FIELDS, CommandReceiver

BOOT, SESSION = 1234, 99
DT = 0.002


class Driver:
    """The simulated driver (no camera) and a controller's end of its LCM."""

    def __init__(self, scenario):
        self.lcm = DrakeLcm("memq://")
        self.driver = MakeRobotDriver(scenario, lcm=self.lcm, seed=0, boot=BOOT, camera=False)
        self.sim = Simulator(self.driver.diagram)
        self.sim.Initialize()
        self.receiver = self.driver.diagram.GetSubsystemByName("command_receiver")
        self.hold = np.array(self.applied())
        self.index = command_limits(scenario)[2]
        self.driver.station_step = scenario.plant_config.time_step
        self.seq = 0

    def context(self):
        return self.receiver.GetMyContextFromRoot(self.sim.get_context())

    def status(self) -> dict:
        return dict(zip(DRIVER_FIELDS, self.receiver.GetOutputPort("driver.status").Eval(self.context())))

    def applied(self) -> np.ndarray:
        return self.receiver.GetOutputPort("robot.joint_position_command").Eval(self.context())

    def measured(self) -> np.ndarray:
        station = self.driver.station
        state = station.GetOutputPort("robot.state_estimated").Eval(station.GetMyContextFromRoot(self.sim.get_context()))
        return np.asarray(state)

    def command(self, q, *, boot=BOOT, session=SESSION, seq=None):
        if seq is None:
            self.seq += 1
            seq = self.seq
        t = self.sim.get_context().get_time()
        self.lcm.Publish("TALOS_COMMAND", encode_command(q, int(t * 1e6), boot=boot, session=session, seq=seq).encode())

    def run(self, seconds, q=None, flush=True, **kw):
        """Steps by DT for `seconds`, commanding `q` at every step (None: silence), then (with
        `flush`) to the driver's next tick (it reads at its 8 ms plant step): every command read."""
        t = self.sim.get_context().get_time()
        for k in range(int(round(seconds / DT))):
            if q is not None:
                self.command(q, **kw)
            self.sim.AdvanceTo(t + (k + 1) * DT)
        if not flush:
            return
        step = self.driver.station_step
        self.sim.AdvanceTo((np.floor(self.sim.get_context().get_time() / step + 1e-6) + 1) * step + 1e-9)


def test_the_driver_holds_the_measured_posture_when_commands_stop(memq_scenario, caplog):
    d = Driver(memq_scenario)
    target = d.hold.copy()  # the posture-hold command: the robot stands
    d.run(0.2, target)
    s = d.status()
    assert s["commands_received"] == 100 and s["holding"] == 0 and s["timeouts"] == 0
    assert np.array_equal(d.applied(), np.float32(target))  # float32 on the wire
    step, timeout = memq_scenario.plant_config.time_step, memq_scenario.hardware.driver_command_timeout
    with caplog.at_level(logging.WARNING):
        d.run(timeout - step, flush=False)  # silence, less than 20 ms since the last command read
        assert d.status()["holding"] == 0
        d.run(2 * step, flush=False)  # beyond 20 ms: held at the driver's next tick
    s = d.status()
    assert s["holding"] == 1 and s["timeouts"] == 1 and "no valid command" in caplog.text
    held = np.array(d.applied())
    measured = d.measured()[d.index]
    offset = d.hold - np.asarray(d.driver.station.GetOutputPort("robot.state_estimated").Eval(
        d.driver.station.CreateDefaultContext()))[d.index]
    assert np.allclose(held, measured + offset, atol=2e-3)  # the measured posture (the servos' sag added)
    d.run(0.3)
    assert np.array_equal(d.applied(), held) and abs(d.measured()[6] - 1.0) < 0.1  # held, standing
    d.run(0.02, target)  # commands again: followed
    assert d.status()["holding"] == 0 and np.array_equal(d.applied(), np.float32(target))


def test_the_driver_takes_commands_only_from_a_controller_that_began_after_it(memq_scenario):
    d = Driver(memq_scenario)
    moved = d.hold + 0.01
    d.run(0.05, moved, boot=BOOT + 1)  # a leftover controller: it echoes another boot's id
    s = d.status()
    assert s["commands_received"] == 0 and s["rejected_foreign"] == 25 and s["holding"] == 1
    assert np.array_equal(d.applied(), d.hold)
    d.run(0.02, d.hold)  # this driver's controller: it holds the driver
    assert d.status()["session"] == SESSION and d.status()["commands_received"] == 10
    d.command(moved, seq=d.seq)  # a replayed sequence number
    d.command(moved, seq=d.seq - 5)  # and an older one
    d.run(0.004, d.hold)
    s = d.status()
    assert s["rejected_order"] == 2 and s["commands_rejected"] == 27
    assert np.array_equal(d.applied(), np.float32(d.hold))
    d.run(0.03, moved, session=SESSION + 1)  # a second controller, while the first one is silent
    s = d.status()  # refused until the first has been silent for SESSION_TIMEOUT; meanwhile the
    assert s["rejected_foreign"] == 40 and s["timeouts"] == 1  # robot holds its measured posture
    assert not np.allclose(d.applied(), moved, atol=5e-3)


def test_the_driver_acts_on_the_estop_itself_and_a_release_then_a_command_ends_it(memq_scenario):
    d = Driver(memq_scenario)
    d.run(0.05, d.hold)
    d.lcm.Publish("TALOS_ESTOP", encode_named({"estop": 1.0}).encode())
    d.lcm.Publish("TALOS_ESTOP", encode_named({"estop": 0.0}).encode())  # a pulse: latched anyway
    d.run(0.05, d.hold + 0.02)
    s = d.status()
    assert s["estop"] == 1 and s["holding"] == 1 and s["timeouts"] == 0
    held = np.array(d.applied())
    assert not np.allclose(held, np.float32(d.hold + 0.02), atol=1e-3)  # the commands are not obeyed
    d.lcm.Publish("TALOS_ESTOP", encode_named({"estop": 0.0, "release": 1.0}).encode())
    d.run(0.008)  # released, but no command yet: still held
    assert d.status()["estop"] == 1 and d.status()["holding"] == 1
    d.run(0.02, d.hold + 0.001)
    s = d.status()
    assert s["estop"] == 0 and s["holding"] == 0 and s["releases"] == 1
    assert np.array_equal(d.applied(), np.float32(d.hold + 0.001))


def test_garbage_on_the_drivers_channels_is_counted_and_the_estop_fails_safe(memq_scenario):
    d = Driver(memq_scenario)
    d.run(0.02, d.hold)
    for junk in (b"", b"\x00" * 7, b"not an lcm message at all", bytes(range(256)) * 10):
        d.lcm.Publish("TALOS_COMMAND", junk)
    d.run(0.02, d.hold)
    s = d.status()
    assert s["undecodable"] == 4 and s["commands_received"] == 20 and s["estop"] == 0
    d.lcm.Publish("TALOS_ESTOP", b"\xff\xfe garbage")  # the safety channel: unreadable is a stop
    d.run(0.01, d.hold)
    assert d.status()["estop"] == 1


@pytest.fixture
def driver_dies_mid_run(monkeypatch):
    """A fault in the driver's firmware: its receiver raises once 0.2 s have passed."""
    update = CommandReceiver._update

    def faulty(self, context, discrete_state):
        if context.get_time() > 0.2:
            raise RuntimeError("the receiver's firmware faulted")
        return update(self, context, discrete_state)
    monkeypatch.setattr(CommandReceiver, "_update", faulty)


def test_a_dead_in_process_driver_is_one_error_line_and_a_non_zero_exit(driver_dies_mid_run, capsys):
    code = run.main(["hardware", "--lcm-url", "memq://", "--sim-robot", "--task", "reach", "--mode", "stand",
                     "--duration", "1", "--realtime", "100", "--json"])
    out, err = capsys.readouterr()
    errors = [line for line in err.splitlines() if line.startswith("error:")]
    assert code == 2 and len(errors) == 1 and "driver died" in errors[0] and "firmware faulted" in errors[0]
    assert out.strip() == ""  # no figures for a run that did not end


def test_a_driver_process_that_ends_is_reported_with_its_last_words(memq_scenario, tmp_path):
    process = spawn_driver(task="reach", lcm_url="memq://", seed=0, scenario_file=str(tmp_path / "missing.yaml"),
                           drop_state_after=None, camera=False)
    lcm = DrakeLcm("memq://")
    with pytest.raises(DriverDied, match=r"ended \(exit code 2\).*no such file"):
        wait_for_first_messages(lcm, Listener(lcm, memq_scenario.hardware.channels), memq_scenario,
                                need_camera=False, process=process)
