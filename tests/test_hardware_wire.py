"""Every subscriber survives every message (systems/lcm_wire.py, docs/hardware.md §Safety):
bytes that do not decode, on every channel, in the controller and in the driver alike, are
counted, logged at most once a second per channel, and never raised. memq:// only."""
import logging

from drake import lcmt_robot_state
from pydrake.lcm import DrakeLcm

from apps.hardware import run_hardware
from diagrams.scenario import LcmChannels
from systems.lcm_robot_interface import encode_named
from systems.lcm_wire import LcmWire

GARBAGE = (b"", b"\x00", b"\xff" * 9, b"definitely not an LCM message", bytes(range(256)) * 40)


def test_the_wire_hands_over_every_message_in_order_and_never_raises():
    lcm = DrakeLcm("memq://")
    wire = LcmWire(lcm, "X", lcmt_robot_state, clock=iter(range(100)).__next__, capacity=5)
    for k in range(3):
        lcm.Publish("X", encode_named({"k": k}, utime=k).encode())
        lcm.Publish("X", GARBAGE[k])
    taken = wire.take(0)
    assert [None if m is None else m.utime for _, m, _ in taken.messages] == [None, 1, None, 2, None]
    assert taken.dropped == 1 and taken.cursor == 6  # 6 arrived, 5 kept: one lost, and counted
    assert [r for r, _, _ in taken.messages] == [1, 2, 3, 4, 5]  # receipt times, in order
    assert wire.take(taken.cursor).messages == []  # nothing new
    again = wire.take(3)  # another Context's cursor: its own messages
    assert len(again.messages) == 3 and again.dropped == 0


def test_garbage_on_every_channel_is_counted_and_the_stand_goes_on(memq_scenario, caplog):
    """A hostile publisher on the controller's and the driver's LCM, in the lockstep: bytes that
    do not decode on all six channels every 10 ms; then on the e-stop channel, which fails safe."""
    lcm = DrakeLcm("memq://")
    channels = list(vars(LcmChannels()).values())
    sent = {"n": 0}

    def hostile(t):
        sent["t0"] = sent.get("t0", t)
        if t - sent["t0"] >= 0.05 and round((t - sent["t0"]) / 0.002) % 5 == 0:
            for channel in channels:
                if channel != "TALOS_ESTOP" or t - sent["t0"] > 0.5:
                    lcm.Publish(channel, GARBAGE[sent["n"] % len(GARBAGE)])
            sent["n"] += 1
    with caplog.at_level(logging.WARNING):
        f = run_hardware(task="reach", mode="stand", lcm_url="memq://", sim_robot=True, duration=0.6,
                         realtime=None, lcm=lcm, between=hostile)
    counted = f["undecodable_by_channel"]
    for channel in ("TALOS_STATE", "TALOS_WRENCHES", "HEAD_CAMERA", "HEAD_CAMERA_INFO", "TALOS_ESTOP"):
        assert counted.get(channel, 0) > 0, (channel, counted)
    assert f["driver"]["undecodable"] > 40  # TALOS_COMMAND, read by the robot side
    assert f["fell"] is False and f["commands_sent"] > 250
    assert f["rejected_states_by_reason"].get("undecodable", 0) == counted["TALOS_STATE"]
    assert f["estop"] is True and f["driver"]["estop"] == 1  # unreadable on the safety channel: a stop
    lines = [r.getMessage() for r in caplog.records if "does not decode as" in r.getMessage()]
    assert 5 <= len(lines) <= 7  # once a second per channel (and side): not once a message
    assert sum("watchdog" in r.getMessage() for r in caplog.records) < 20  # its trips too
