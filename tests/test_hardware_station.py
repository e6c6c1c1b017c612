"""The hardware-interface station exports the simulation's port names and speaks LCM."""
import numpy as np
from drake import lcmt_robot_state
from pydrake.lcm import DrakeLcm

from diagrams.hardware_station import HARDWARE_ONLY_OUTPUTS, state_limits
from diagrams.scenario import load_scenario
from diagrams.station import MakeStation
from systems.lcm_robot_interface import STATE_NAMES, check_command, encode_state


def ports(d):
    return ({d.get_input_port(i).get_name() for i in range(d.num_input_ports())},
            {d.get_output_port(i).get_name() for i in range(d.num_output_ports())})


def test_same_port_names_as_the_simulated_station():
    scenario = load_scenario(task="reach")
    scenario.lcm_url = "memq://"
    hw_in, hw_out = ports(MakeStation(scenario, hardware=True))
    sim_in, sim_out = ports(MakeStation(scenario))
    # the simulation adds only its sim-only ports (what the camera renders; ground truth)
    assert hw_in == sim_in - {"head_camera.region_of_interest"}
    assert hw_out - set(HARDWARE_ONLY_OUTPUTS) == sim_out - {"contact_results", "query_object", "body_poses", "sim.plant_positions"}
    assert {"robot.state_estimated", "head_camera.rgb_image", "head_camera.depth_image"} <= hw_out


def test_state_and_commands_cross_lcm():
    scenario = load_scenario(task="reach")
    lcm = DrakeLcm("memq://")
    from diagrams.hardware_station import MakeHardwareInterface

    x0 = np.zeros(len(STATE_NAMES))
    station = MakeHardwareInterface(scenario, initial_state=x0, lcm=lcm, boot=5, session=9)
    context = station.CreateDefaultContext()
    assert np.array_equal(station.GetOutputPort("robot.state_estimated").Eval(context), x0)
    sent = np.zeros(len(STATE_NAMES))
    sent[:4] = [0.0, 0.6, 0.0, 0.8]  # a unit base quaternion: anything else is rejected
    sent[7:29] = 0.5 * (np.array(state_limits(scenario)[0]) + np.array(state_limits(scenario)[1]))  # within limits
    msg = encode_state(sent, utime=1, boot=5)
    msg.joint_name, msg.joint_position = msg.joint_name[::-1], msg.joint_position[::-1]  # any order
    lcm.Publish("TALOS_STATE", msg.encode())
    station.GetInputPort("robot.joint_position_command").FixValue(context, sent[7:29] + 0.001)
    dog = station.GetSubsystemByName("state_watchdog")  # its tick reads the wire itself
    dog_context = dog.GetMyMutableContextFromRoot(context)
    dog.CalcForcedUnrestrictedUpdate(dog_context, dog_context.get_mutable_state())
    guard = station.GetSubsystemByName("command_guard")  # then the guard's tick
    guard_context = guard.GetMyMutableContextFromRoot(context)
    guard_context.SetDiscreteState(guard.EvalUniquePeriodicDiscreteUpdate(guard_context).get_vector().value())
    got = station.GetOutputPort("robot.state_estimated").Eval(context)
    assert np.allclose(got, sent, rtol=1e-6)  # lcmt_robot_state carries float32
    received = []
    lcm.Subscribe("TALOS_COMMAND", lambda data: received.append(lcmt_robot_state.decode(data)))
    station.ForcedPublish(context)
    lcm.HandleSubscriptions(0)
    # what the guard sends: the (limited) command, with the boot id it answers, its session, seq 1
    sent_cmd = station.GetOutputPort("robot.joint_position_command_sent").Eval(context)
    q, meta, why = check_command(received[-1])
    assert why == "" and np.allclose(q, sent_cmd, rtol=1e-6)
    assert meta == {"meta:boot": 5, "meta:session": 9, "meta:seq": 1}


def test_wrenches_cross_lcm_and_the_controller_diagram_wires_to_the_hardware_station():
    from pydrake.systems.framework import DiagramBuilder

    from diagrams.hardware_station import MakeHardwareInterface
    from diagrams.whole_body import AddWholeBodyController
    from systems.lcm_robot_interface import encode_wrenches

    scenario = load_scenario(task="reach")
    lcm = DrakeLcm("memq://")
    station = MakeHardwareInterface(scenario, initial_state=np.zeros(len(STATE_NAMES)), lcm=lcm)
    context = station.CreateDefaultContext()
    assert np.array_equal(station.GetOutputPort("right_hand.wrench_measured").Eval(context), np.zeros(6))
    sent = {"right_hand": np.array([0, 0, 0, 1.0, -2.0, 80.0]), "left_foot": np.arange(6.0)}
    lcm.Publish("TALOS_WRENCHES", encode_wrenches(sent, utime=1).encode())
    dec = station.GetSubsystemByName("wrench_decoder")  # its tick reads the wire itself
    dec_context = dec.GetMyMutableContextFromRoot(context)
    dec_context.SetDiscreteState(dec.EvalUniquePeriodicDiscreteUpdate(dec_context).get_vector().value())
    for e, w in sent.items():
        assert np.array_equal(station.GetOutputPort(f"{e}.wrench_measured").Eval(context), w)
    assert np.array_equal(station.GetOutputPort("left_hand.wrench_measured").Eval(context), np.zeros(6))

    # The very builder of the simulation's controller diagram, against the hardware station.
    scenario.lcm_url = "memq://"
    builder = DiagramBuilder()
    hw = builder.AddNamedSystem("station", MakeStation(scenario, hardware=True))
    wb = AddWholeBodyController(builder, hw, scenario)
    diagram = builder.Build()
    assert diagram.GetSubsystemByName("seiko_controller") is wb.controller
