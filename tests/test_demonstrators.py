"""Scripted demonstrators: their decisions on hand-made inputs (no long simulation)."""
import itertools

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from shapely.geometry import LineString

from diagrams.tasks import dishwasher, push as push_task
from systems import push_model
from diagrams.scenario import load_scenario
from diagrams.tasks import get_task, task_names
from diagrams.tasks.push import welded_pose
from systems.demonstrator_tbox import DemoState, PushDemonstrator
from systems.push_model import (BALL_RADIUS, SITES, SUPPORT_AWAIT_S, SUPPORT_Z, TAG_IN_BOX, X_FAR, box_error, box_from_tag, rot2,
                                seen_distance)

TARGET = np.array([0.58, 0.02, 0.0])
HOME = {"left_hand": np.array([0.36, 0.30, 0.795]), "right_hand": np.array([0.36, -0.27, 0.808])}


def _tag7(box):
    x, y, yaw = box
    p = np.array([x, y]) + rot2(yaw) @ TAG_IN_BOX
    return np.r_[p, 0.851, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]


def _demo(seed=3, shape="tbox", **kw):
    return PushDemonstrator(tag_id=1, rng=np.random.default_rng(seed), target_xy_yaw=TARGET, shape=shape, **kw)


def _state(box, contact=0.0):
    st = DemoState()
    st.box = np.asarray(box, float)
    st.contact = contact
    return st


def test_box_pose_from_the_tag_knows_the_tag_offset():
    box = np.array([0.53, -0.04, 0.3])
    assert np.allclose(box_from_tag(_tag7(box)), box, atol=1e-9)
    e, eyaw = box_error(box, TARGET)
    assert np.allclose(rot2(box[2]) @ e, TARGET[:2] - box[:2]) and eyaw == pytest.approx(-0.3)


def test_target_and_tasks_come_from_the_scenario():
    scenario = load_scenario(task="tbox")
    X = welded_pose(scenario, "tbox_target::target")
    assert np.allclose(X.translation()[:2], TARGET[:2])
    assert {"tbox", "ubox"} <= set(task_names())
    from diagrams.commanders import velocity_commander
    from diagrams.loop_builder import build_loop

    for task in ("tbox", "ubox"):
        scenario = load_scenario(task=task)
        loop = build_loop(scenario, seed=0, add_commander=velocity_commander(
            get_task(task).demonstrator_source(scenario, 0)))
        demo = loop.diagram.GetSubsystemByName("demonstrator")
        X = welded_pose(scenario, f"{task}_target::target")
        assert np.allclose(demo._target[:2], X.translation()[:2])      # the scenario's target
        assert demo._shape == task
        assert demo.GetInputPort(f"tag_{scenario.tags[0].id}.pose")    # it sees the task's tag


def test_start_range_is_never_already_solved_and_stays_on_the_table():
    scenario = load_scenario(task="tbox")
    rnd = scenario.randomization[0].in_distribution
    x0, y0 = 0.525, 0.02
    for dx, dy, dyaw in itertools.product(*zip(rnd.min, rnd.max)):
        box = np.array([x0 + dx, y0 + dy, np.radians(dyaw)])
        assert seen_distance("tbox", box, TARGET) > 0.5
        minx, miny, maxx, maxy = push_model.outline("tbox", *box).bounds
        assert minx > 0.35 - 0.05 and maxx < 1.25 and abs(miny) < 0.7 and abs(maxy) < 0.7


def test_choices_follow_the_seen_error():
    d = _demo()
    kind, pushes = d.choose(np.array([0.53, 0.08, 0.0]))  # too far to +y: left hand pushes it back
    assert kind == "lateral" and list(pushes) == ["left_hand"] and pushes["left_hand"][0].endswith("_L")
    kind, pushes = d.choose(np.array([0.53, -0.05, 0.0]))
    assert kind == "lateral" and list(pushes) == ["right_hand"] and pushes["right_hand"][0].endswith("_R")
    kind, pushes = d.choose(np.array([0.52, 0.02, 0.1]))  # behind and turned: both wings, left more
    assert kind == "wings" and pushes["left_hand"][1] > pushes["right_hand"][1] > 0
    kind, pushes = d.choose(np.array([0.53, 0.08, 0.01]))  # to the side, hardly turned: next to the bar
    assert kind == "lateral" and pushes["left_hand"][0] == "corner_L"
    for yaw in (-0.05, 0.05):  # in place but turned: turn it from the side, never push it farther
        box = np.array([0.58, 0.02, yaw])
        kind, pushes = d.choose(box)
        assert kind == "lateral" and len(pushes) == 1
        (name, dist, _), = pushes.values()
        after = d.predict(box, name, d.push_distance(dist))
        assert abs(after[2]) < 0.5 * abs(yaw) and seen_distance("tbox", after, TARGET) < seen_distance("tbox", box, TARGET)
    kind, _ = d.choose(TARGET + [0.001, 0.001, 0.002])
    assert kind == "done"


def test_the_shared_operator_plans_only_its_left_hand_and_never_the_support():
    d, both = _demo(hands=("left_hand",)), _demo()
    assert d.choose(np.array([0.53, 0.08, 0.0]))[0] == "lateral"  # a left push: its own
    box = np.array([0.53, -0.05, 0.0])  # to -y: the right hand's push, the policy's
    kind, pushes = d.choose(box)
    assert both.choose(box)[0] == "lateral" and list(both.choose(box)[1]) == ["right_hand"]
    if kind != "wait":  # a push of its own that the model says brings the box nearer
        (name, dist, _), = pushes.values()
        assert list(pushes) == ["left_hand"] and d._push_cost(box, name, d.push_distance(dist)) \
            < seen_distance("tbox", box, TARGET)
    assert d.choose(np.array([0.58, -0.06, 0.0]))[0] == "wait"  # only to -y: nothing of its own helps
    kind, pushes = d.choose(np.array([0.52, 0.02, 0.1]))  # both wings wanted: its best own push
    assert both.choose(np.array([0.52, 0.02, 0.1]))[0] == "wings" and list(pushes) in (["left_hand"], [])
    box = np.array([0.575, 0.045, 0.08])  # beyond the unsupported reach: the two-hand one supports
    kind, pushes = d.choose(box)
    steps = d.plan(_state(box), HOME, kind, pushes)
    assert all(s.contact is None and "right_hand" not in s.way for s in steps)  # the support is the policy's
    awaits = [s for s in steps if s.wait is not None]  # but it gives the policy time to put it down
    assert [(s.tag.split(":")[1], s.wait, s.wait_s) for s in awaits] == [("await_support", "on", SUPPORT_AWAIT_S)]
    assert steps.index(awaits[0]) == len(steps) - 3  # after the approach, before the push
    assert max(w[0] for w in steps[-2].way["left_hand"]) > X_FAR  # it reaches out all the same
    near = d.plan(_state(np.array([0.53, 0.08, 0.0])), HOME, *d.choose(np.array([0.53, 0.08, 0.0])))
    assert all(s.wait is None for s in near)  # within the unsupported reach it does not wait
    for b in (np.array([0.575, -0.01, -0.05]), TARGET + [0.02, -0.03, 0.0]):  # near: fine pushes
        kind, pushes = d.fine_choose(b)
        assert kind == "wait" or set(pushes) == {"left_hand"}
    with pytest.raises(ValueError, match="hands"):
        _demo(hands=("right_hand",))


def test_the_shared_operator_waits_for_the_policy_instead_of_giving_up():
    d = _demo(hands=("left_hand",))
    box = np.array([0.58, -0.06, 0.0])  # only a right-hand push helps
    st = _state(box)
    st.seen_at = 5.0
    d._decide(st, 5.0, dict(HOME))
    assert [s.tag for s in st.steps] == ["wait"] and st.steps[0].dwell == pytest.approx(2.0)
    assert set(st.steps[0].way) == {"left_hand"} and st.done == 0.0 and st.stalled == 0
    st = _state(np.array([0.53, 0.08, 0.0]))
    st.stalled, st.best_seen = 5, 0.1  # its pushes have stopped helping
    d._decide(st, 9.0, dict(HOME))
    assert [s.tag for s in st.steps] == ["wait"] and st.stalled == 0 and st.done == 0.0


def test_the_shared_operator_pushes_when_the_support_comes_or_its_wait_runs_out():
    d = _demo(hands=("left_hand",))
    box = np.array([0.575, 0.045, 0.08])
    for contact, popped_by in ((1.0, 0.0), (0.0, SUPPORT_AWAIT_S)):
        st = _state(box)
        st.steps = [s for s in d.plan(st, HOME, *d.choose(box)) if s.wait is not None]
        st.t_step, t = 10.0, 10.0
        while st.steps and t < 10.0 + 2 * SUPPORT_AWAIT_S:
            t += 0.01
            d._follow_step(st, t, dict(HOME), contact)
        assert not st.steps and t - 10.0 == pytest.approx(popped_by, abs=0.03)


def test_the_push_model_turns_and_slides_as_quasi_static_pushing_does():
    d = _demo()
    box = np.array([0.55, 0.02, 0.0])
    both = d.predict(box, "wings", 0.01)  # both wings: straight away from the robot
    assert np.allclose(both, box + [0.01, 0.0, 0.0], atol=1e-9)
    left = d.predict(box, "wing_L", 0.01)  # the +y wing alone: turns clockwise, slides less
    assert left[2] < 0 and 0 < left[0] - box[0] < 0.01
    stem = d.predict(box, "stem_L", 0.01)  # the stem's end toward -y: turns counterclockwise
    assert stem[2] > 0 and stem[1] < box[1]


def test_far_left_push_adds_the_support_and_a_right_push_removes_it():
    d = _demo()
    box = np.array([0.575, 0.045, 0.08])  # push the bar's +y end: beyond the unsupported reach
    kind, pushes = d.choose(box)
    assert kind == "lateral" and "left_hand" in pushes
    steps = d.plan(_state(box), HOME, kind, pushes)
    tags = [s.tag for s in steps]
    assert tags[:3] == ["support:move", "support:descend", "support:enable"]
    assert steps[1].way["right_hand"][-1][2] == pytest.approx(SUPPORT_Z)
    assert SUPPORT_Z == pytest.approx(0.75 + BALL_RADIUS - 0.004)
    assert steps[2].contact == 1.0 and steps[2].wait == "on"
    assert max(w[0] for w in steps[-2].way["left_hand"]) > X_FAR
    assert all("right_hand" not in s.way for s in steps[3:])  # the support stays put
    # A right-hand push while supported: release first, then lift off the table.
    box = np.array([0.55, -0.03, 0.0])
    kind, pushes = d.choose(box)
    assert "right_hand" in pushes
    steps = d.plan(_state(box, contact=1.0), dict(HOME, right_hand=np.r_[0.46, -0.26, SUPPORT_Z]), kind, pushes)
    assert steps[0].tag == "support:release" and steps[0].contact == 0.0 and steps[0].wait == "off"


@pytest.mark.parametrize("shape", ["tbox", "ubox"])
def test_routes_keep_the_hands_off_the_box(shape):
    d = _demo(shape=shape)
    rng = np.random.default_rng(0)
    for _ in range(25):
        box = np.r_[0.525 + rng.uniform(-0.03, 0.03), 0.02 + rng.uniform(-0.08, 0.08), np.radians(rng.uniform(-20, 20))]
        poly = push_model.outline(shape, *box)
        for name in SITES[shape]:
            if name == "back":
                continue
            hand = "left_hand" if name.endswith("_L") else "right_hand"
            r = 0.05
            c, u = d.site_world(box, name)
            stage = np.r_[c - u * (r + 0.05), 0.8]
            pts = [HOME[hand]] + d.path(box, hand, HOME[hand], stage, r)
            for p, q in zip(pts, pts[1:]):
                assert LineString([p[:2], q[:2]]).distance(poly) > r - 0.012, (shape, name, box)


def test_push_outcome_scores_the_best_overlap():
    on = np.r_[TARGET[:2], 0.75, 1, 0, 0, 0]
    off = np.r_[TARGET[:2] + [0.0, 0.4], 0.75, 1, 0, 0, 0]
    frames = {"truth.box.pose": np.stack([off, on, off]), "truth.target.pose": np.stack([on] * 3)}
    out = push_task.push_outcome(frames, "tbox")
    assert out["success"] and out["best_distance"] < 1e-6 and out["final_distance"] > 0.9
    frames["truth.box.pose"] = np.stack([off] * 3)
    assert not push_task.push_outcome(frames, "tbox")["success"]


def test_system_starts_still_and_ends_at_the_timeout():
    d = _demo(timeout=0.5)
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    d.GetInputPort("tag_1.pose").FixValue(ctx, _tag7([0.53, 0.0, 0.1]))
    d.GetInputPort("tag_1.tau").FixValue(ctx, [0.03])
    for h in HOME:
        d.GetInputPort(f"{h}.pose_command").FixValue(ctx, np.r_[HOME[h], 1, 0, 0, 0])
    d.GetInputPort("right_hand.contact_state").FixValue(ctx, [0.0])
    sim.AdvanceTo(0.3)          # within its settling time (≥ 0.5 s): hands still but for tremor
    for h in HOME:
        v = d.GetOutputPort(f"{h}.velocity_command").Eval(ctx)
        assert v.shape == (6,) and np.linalg.norm(v[3:]) < 0.02
    assert d.GetOutputPort("right_hand.contact_request").Eval(ctx)[0] == 0.0
    assert d.GetOutputPort("done").Eval(ctx)[0] == 0.0
    sim.AdvanceTo(0.6)
    assert d.GetOutputPort("done").Eval(ctx)[0] == 1.0


def test_episodes_differ_by_seed():
    a, b = _demo(seed=1), _demo(seed=2)
    assert a.style != b.style and a.style == _demo(seed=1).style
    with pytest.raises(ValueError):
        _demo(shape="cylinder")


def _wing_push(box=(0.5735, 0.0197, -0.0475)):
    """In place but turned: the right wing, the right hand near its reach."""
    d = _demo()
    box = np.array(box)
    kind, pushes = d.choose(box)
    assert kind == "wings" and list(pushes) == ["right_hand"]
    st = _state(box)
    st.steps = d.plan(st, HOME, kind, pushes)
    st.push = {h: (n, d.push_distance(dist)) for h, (n, dist, _) in pushes.items()}
    st.push_box = box.copy()
    return d, st, kind, pushes


def test_a_push_that_hardly_moved_the_box_reaches_deeper_next_time():
    d, st, kind, pushes = _wing_push()
    box = st.box
    r0 = dict(st.r_eff["right_hand"])
    st.depth = {"right_hand": 0.0}  # its command reached the planned end
    d.learn(st, box, box + [0.0003, 0.0, 0.0])
    assert st.r_eff["right_hand"]["x"] < r0["x"] and st.r_eff["right_hand"]["y"] == r0["y"]
    goal0 = d.plan(_state(box), HOME, kind, pushes)[1].way["right_hand"][0]
    st2 = _state(box)
    st2.r_eff = {h: dict(r) for h, r in st.r_eff.items()}
    goal1 = d.plan(st2, HOME, kind, pushes)[1].way["right_hand"][0]
    assert goal1[0] > goal0[0]


def test_the_offset_learns_from_how_far_the_command_went_past_the_planned_end():
    d, st, _, _ = _wing_push()
    box, r0 = st.box, st.r_eff["right_hand"]["x"]
    planned = st.push["right_hand"][1]
    st.depth = {"right_hand": 0.0}
    d.learn(st, box, box + [planned + 0.01, 0.0, 0.0])  # the box went 1 cm farther: the hand is bigger
    assert st.r_eff["right_hand"]["x"] > r0
    d, st, _, _ = _wing_push()
    st.depth = {"right_hand": 0.01}  # it took 1 cm more to move the box as planned: it lags
    d.learn(st, box, box + [planned, 0.0, 0.0])
    assert st.r_eff["right_hand"]["x"] == pytest.approx(r0 - 0.7 * 0.01, abs=2e-3)
    d, st, _, _ = _wing_push()
    st.depth = {"right_hand": 0.05}  # one odd push moves the offset by at most LEARN_STEP
    d.learn(st, box, box + [planned, 0.0, 0.0])
    assert st.r_eff["right_hand"]["x"] == pytest.approx(r0 - 0.01, abs=2e-3)
    d, st, _, _ = _wing_push()
    st.depth = {"right_hand": -np.inf}  # never got to the side: no news
    d.learn(st, box, box)
    assert st.r_eff["right_hand"]["x"] == r0


def test_a_push_ends_on_the_tag_or_blind_just_past_its_planned_end():
    d, st, _, _ = _wing_push()
    while not st.steps[0].tag.endswith(":push"):
        st.steps.pop(0)
    step = st.steps[0]
    end, u = st.nominal["right_hand"]
    at = lambda depth: {"left_hand": HOME["left_hand"], "right_hand": np.r_[end + u * depth, 0.8]}
    st.seen_at = 10.0
    d._watch_push(st, 11.0, step, at(-0.006))  # hidden, not yet near the planned end
    assert not np.array_equal(step.way["right_hand"][0], st.post["right_hand"])
    d._watch_push(st, 10.1, step, at(0.01))  # seen, the box not moved yet: go on past the end
    assert not np.array_equal(step.way["right_hand"][0], st.post["right_hand"])
    d._watch_push(st, 11.0, step, at(0.01))  # hidden now, and past the end: back off
    assert np.array_equal(step.way["right_hand"][0], st.post["right_hand"])
    assert st.depth["right_hand"] == pytest.approx(0.01)
    d, st, _, _ = _wing_push()
    while not st.steps[0].tag.endswith(":push"):
        st.steps.pop(0)
    step = st.steps[0]
    d._watch_push(st, 11.0, step, at(-0.003))  # hidden, just short of the end: stop, under-push
    assert np.array_equal(step.way["right_hand"][0], st.post["right_hand"])
    d, st, _, _ = _wing_push()
    while not st.steps[0].tag.endswith(":push"):
        st.steps.pop(0)
    step = st.steps[0]
    st.seen_at = 10.0
    st.box = st.push_box + [st.push["right_hand"][1], 0.0, 0.0]  # seen moved as far as wanted
    d._watch_push(st, 10.1, step, at(-0.01))
    assert np.array_equal(step.way["right_hand"][0], st.post["right_hand"])


def test_dishwasher_demonstrator_reads_cabinet_and_drawers_from_the_true_tag_frames():
    """The operator's geometry: the cabinet from its top tag, each drawer's front and
    opening from its tag (here the tags' true frames, as a perfect camera would see them)."""
    from diagrams.station import MakeStation, station_plant
    from systems.demonstrator_dishwasher import LOWER_TAG, TOP_TAG, UPPER_TAG, DishwasherDemonstrator

    scenario = load_scenario(task="dishwasher")
    scenario.random_seed = 5
    station = MakeStation(scenario, seed=5)
    plant = station_plant(station)
    pc = plant.CreateDefaultContext()  # the drawers open as the scenario sets them

    def tag7(frame):
        X = plant.GetFrameByName(frame.split("::")[1]).CalcPoseInWorld(pc)
        return np.r_[X.translation(), X.rotation().ToQuaternion().wxyz()]

    frames = {t.id: t.frame for t in scenario.tags}
    demo = DishwasherDemonstrator(rng=np.random.default_rng(0))
    cab = demo.cabinet_from_tag(tag7(frames[TOP_TAG]))
    X_cab = plant.GetFrameByName("cabinet").CalcPoseInWorld(pc)
    assert np.allclose(cab[:2], X_cab.translation()[:2], atol=1e-9)
    assert cab[2] == pytest.approx(X_cab.rotation().ToRollPitchYaw().yaw_angle(), abs=1e-9)
    for tag, joint in ((UPPER_TAG, "upper_drawer_slide"), (LOWER_TAG, "lower_drawer_slide")):
        front, opening = demo.drawer_front(cab, tag7(frames[tag]))
        assert opening == pytest.approx(plant.GetJointByName(joint).get_translation(pc), abs=1e-6)
    assert get_task("dishwasher").demonstrator is not None


def test_drawer_outcome_needs_both_drawers_latched_upper_first():
    """Closed means latched: within 5 mm of the stop for 2 s (diagrams/tasks/dishwasher.DRAWER_CLOSED);
    the earlier 2 cm reading is reported beside it as success_lenient."""
    def pose(x, y=0.1, yaw=0.0):
        return np.r_[x, y, 0.5, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]

    def frames(up, low, dt=1.0):
        cab = np.stack([pose(0.55)] * len(up))
        return {"timestamp": np.arange(len(up)) * dt, "truth.cabinet.pose": cab,
                "truth.upper_drawer.pose": np.stack([pose(0.55 - u) for u in up]),
                "truth.lower_drawer.pose": np.stack([pose(0.55 - v) for v in low])}

    ok = dishwasher.drawer_outcome(frames([0.22, 0.0, 0.0, 0.0, 0.0], [0.22, 0.22, 0.002, 0.004, 0.003]))
    assert ok["success"] and ok["success_lenient"] and ok["lower_open_m"] == pytest.approx(0.003)
    assert ok["upper_latched_s"] == 3.0 and ok["lower_latched_s"] == 2.0
    assert dishwasher.drawers_closed(frames([0.22, 0.0, 0.0, 0.0, 0.0], [0.22, 0.22, 0.002, 0.004, 0.003]))
    # 1.5 cm open: closed by the lenient reading, not latched
    near = dishwasher.drawer_outcome(frames([0.22, 0.0, 0.0, 0.0, 0.0], [0.22, 0.22, 0.015, 0.015, 0.015]))
    assert not near["success"] and near["success_lenient"]
    # latched for 1 s only: not yet closed
    brief = frames([0.22, 0.0, 0.0, 0.0, 0.0], [0.22, 0.22, 0.22, 0.001, 0.001])
    assert not dishwasher.drawer_outcome(brief)["success"] and not dishwasher.drawers_closed(brief)
    assert not dishwasher.drawer_outcome(frames([0.22, 0.22, 0.0, 0.0, 0.0], [0.22, 0.0, 0.0, 0.0, 0.0]))["success"]  # lower first
    # closed, then pulled open again (the disturbance trial) and still open at the end
    pulled = frames([0.22, 0.0, 0.0, 0.0, 0.12], [0.22, 0.22, 0.0, 0.0, 0.0])
    assert dishwasher.latched_s(np.array([0.22, 0.0, 0.0, 0.12]), np.arange(4.0)) == 0.0
    assert not dishwasher.drawers_closed(pulled) and not dishwasher.drawer_outcome(pulled)["success"]
    assert dishwasher.drawer_outcome(pulled)["upper_latched_s"] == 0.0


def test_the_dishwasher_demonstrator_pushes_a_drawer_until_it_is_latched():
    """Its push ends only once the tag shows the drawer inside the task's latch (with room for
    the tag's noise), and a closed drawer seen unlatched again is pushed again: demonstrations
    that stop at 12 mm (as before) teach a policy to leave the drawer unlatched."""
    from systems import demonstrator_dishwasher as dd

    assert dishwasher.DRAWER_CLOSED is dd.DRAWER_CLOSED  # one latch, read by the rule and the demonstrator
    assert 0 < dd.HOME <= dd.DRAWER_CLOSED - 0.002
    assert dd.DRAWER_CLOSED < dd.REOPENED < 0.02
    assert dd.PRESS_S > 0  # and presses on a moment once it is home, before backing off


@pytest.mark.slow
@pytest.mark.parametrize("task, target, hands", [
    ("tbox", "box", ("left_hand", "right_hand")),  # both hands go round the box to push it
    ("dishwasher", "upper_drawer", ("left_hand",)),  # the left hand goes to close the upper drawer
])
def test_two_hand_demonstrators_wire_into_the_loop(task, target, hands):
    """3 s of the closed loop (camera, detector, demonstrator, integrator, SEIKO, robot): the
    demonstrator sees its tags, and the commanded and the real hands move toward the task."""
    from diagrams.commanders import velocity_commander
    from diagrams.loop_builder import build_loop

    scenario = load_scenario(task=task)
    loop = build_loop(scenario, seed=0, add_commander=velocity_commander(get_task(task).demonstrator_source(scenario, 0)))
    sim = Simulator(loop.diagram)
    ctx = sim.get_mutable_context()
    demo = loop.diagram.GetSubsystemByName("demonstrator")
    integ = loop.commands.systems["integrator"]
    truth = loop.diagram.GetSubsystemByName("ground_truth")

    def out(system, port):
        return np.array(system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(ctx)))

    def distances():
        goal = out(truth, f"truth.{target}.pose")[:3]
        return {h: (np.linalg.norm(out(integ, f"{h}.pose_command")[:3] - goal),
                    np.linalg.norm(out(truth, f"truth.{h}.pose")[:3] - goal)) for h in hands}

    sim.Initialize()
    start = distances()
    samples = []
    for k in range(1, 13):
        sim.AdvanceTo(0.25 * k)
        samples.append(distances())
        assert out(demo, "done")[0] == 0.0
    tid = scenario.tags[0].id
    assert out(loop.parts.detector, f"tag_{tid}.tau")[0] < 0.1  # the demonstrator's tag is tracked
    for h in hands:
        commanded = np.array([start[h][0]] + [s[h][0] for s in samples])
        real = np.array([start[h][1]] + [s[h][1] for s in samples])
        assert commanded[-1] < commanded[0] - 0.07, (h, commanded.round(3))
        assert np.all(np.diff(commanded) < 0.005), (h, commanded.round(3))  # toward it, not about
        assert real[-1] < real[0] - 0.05, (h, real.round(3))  # SEIKO takes the real hand there
        assert np.all(np.diff(real) < 0.01), (h, real.round(3))


def _drawer_dataset(root, takes):
    """A dishwasher dataset of synthetic takes, each (lower drawer's final opening, base drop)."""
    from policies.dataset import DatasetWriter
    from policies.synthetic import reach_episode

    def pose(x):
        return np.tile(np.r_[x, 0.1, 0.5, 1.0, 0, 0, 0], (N, 1))

    N = 300   # 3 s: a drawer counts as closed once latched for 2 s (dishwasher.DRAWER_DWELL_S)
    names7 = ["x", "y", "z", "qw", "qx", "qy", "qz"]
    extra = {f"truth.{n}.pose": ((7,), names7) for n in ("cabinet", "upper_drawer", "lower_drawer")}
    extra["robot.state"] = ((7,), ["qw", "qx", "qy", "qz", "x", "y", "z"])
    writer = DatasetWriter(root, task_name="dishwasher", tag_ids=[3, 4, 5], extra_features=extra)
    rng = np.random.default_rng(0)
    for k, (lower_open, drop) in enumerate(takes):
        ep = {c: v[:N] for c, v in reach_episode(rng, mode=1, tag_ids=[3, 4, 5]).items()}
        ep |= {"truth.cabinet.pose": pose(0.55), "truth.upper_drawer.pose": pose(0.55),
               "truth.lower_drawer.pose": pose(0.55 - lower_open)}
        z = np.linspace(1.0, 1.0 - drop, N)
        ep["robot.state"] = np.c_[np.tile([1.0, 0, 0, 0, 0, 0], (N, 1)), z]
        writer.add_episode(ep, scenario_yaml="synthetic: {}\n", seed=k)
    return str(root)


def test_successful_episodes_are_scored_again_from_the_recorded_columns(tmp_path):
    """A fall and a failed take stay in the dataset; `train --successful-only` skips them."""
    from apps.collect import successful_episodes

    d = _drawer_dataset(tmp_path / "d", [(0.0, 0.0), (0.2, 0.0), (0.0, 0.5), (0.004, 0.0)])
    assert successful_episodes(d) == [0, 3]


def test_successful_only_on_a_dataset_without_a_success_is_one_error_line(tmp_path, capsys):
    import run

    d = _drawer_dataset(tmp_path / "d", [(0.2, 0.0), (0.0, 0.5)])
    out = tmp_path / "ckpt"
    assert run.main(["train", "--dataset", d, "--method", "flow", "--out", str(out), "--successful-only"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("error: --successful-only: no episode of dataset") and "succeeded" in err
    assert not out.exists()


def test_when_an_arm_hides_the_tag_the_hands_go_home_to_clear_the_view():
    d = _demo()
    st = _state([0.56, 0.02, 0.02])
    near = {"left_hand": np.array([0.50, 0.16, 0.785]), "right_hand": np.array([0.55, -0.12, 0.8])}
    d._clear_view(st, 12.0, near)
    (step,) = st.steps
    assert step.tag == "look" and st.t_step == 12.0
    homes = d.homes(st.box)
    for h in near:
        assert np.allclose(step.way[h][-1], homes[h])
    st = _state([0.56, 0.02, 0.02], contact=1.0)  # a right hand resting on the table stays there
    d._clear_view(st, 12.0, near)
    assert list(st.steps[0].way) == ["left_hand"]


def test_the_operator_learns_how_much_a_kind_of_site_turns_the_box():
    d = _demo()
    before = np.array([0.575, 0.015, 0.0])
    modelled = d.predict(before, "corner_R", 0.005)
    seen = modelled.copy()
    seen[2] = 3.0 * modelled[2]  # the box turned three times as much as modelled
    st = _state(before)
    d.learn_turn(st, "corner_R", before, seen)
    assert st.turn["corner"] == pytest.approx(np.sqrt(3.0), rel=0.05)
    turned_more = d.predict(before, "corner_L", 0.005, st.turn["corner"])  # the mirrored site too
    assert abs(turned_more[2]) > 1.5 * abs(d.predict(before, "corner_L", 0.005)[2])
    st2 = _state(before)
    d.learn_turn(st2, "corner_R", before, before + [0.0, 0.0001, 0.0])  # hardly moved: no news
    assert st2.turn == {}


def test_a_site_whose_push_hid_the_tag_is_avoided_when_another_does_nearly_as_well():
    d = _demo()
    box = np.array([0.58, 0.02, -0.05])  # in place, turned: a lateral push turns it
    kind, pushes = d.fine_choose(box)
    (first, _, _), = pushes.values()
    kind, pushes = d.fine_choose(box, hiding=frozenset({first}))
    (second, _, _), = pushes.values()
    assert second != first


def test_a_blind_push_that_stopped_before_the_side_teaches_nothing():
    d, st, _, _ = _wing_push()
    box, r0 = st.box, dict(st.r_eff["right_hand"])
    st.depth = {"right_hand": -0.006}  # stopped 6 mm short of a shorter push: never touched
    st.push = {"right_hand": ("wing_R", 0.004)}
    d.learn(st, box, box)
    assert st.r_eff["right_hand"] == r0


def test_dishwasher_demonstrator_pushes_a_reopened_drawer_shut_again_then_goes_on():
    """Mid-plan (the lower drawer's phase), the upper drawer it closed is seen 10 cm open
    again: it goes back to push that one shut, then returns to the lower drawer."""
    from systems import demonstrator_dishwasher as dw

    demo = dw.DishwasherDemonstrator(rng=np.random.default_rng(0))
    sim = Simulator(demo)
    ctx = sim.get_mutable_context()
    cabinet = np.array([0.52, 0.12, 0.0])
    top = np.r_[cabinet[:2] + dw.TOP_TAG_IN_CABINET[:2], dw.TOP_TAG_IN_CABINET[2], 1, 0, 0, 0]

    def drawer_tag(opening):
        p = np.r_[cabinet[:2], 0.0] - opening * np.array([1.0, 0, 0]) + dw.DRAWER_TAG_IN_DRAWER
        return np.r_[p, 1, 0, 0, 0]

    demo.GetInputPort("tag_3.pose").FixValue(ctx, top)
    demo.GetInputPort("tag_4.pose").FixValue(ctx, drawer_tag(0.10))
    demo.GetInputPort("tag_5.pose").FixValue(ctx, drawer_tag(0.20))
    for t in (3, 4, 5):
        demo.GetInputPort(f"tag_{t}.tau").FixValue(ctx, [0.03])
    for h in HOME:
        demo.GetInputPort(f"{h}.pose_command").FixValue(ctx, np.r_[HOME[h], 1, 0, 0, 0])
    demo.GetInputPort("right_hand.contact_state").FixValue(ctx, [1.0])
    st = ctx.get_mutable_abstract_state(0).get_mutable_value()
    st.phase, st.step, st.closed, st.cabinet, st.hesitated = dw.LOWER, 1, (dw.UPPER_TAG,), cabinet, True
    sim.AdvanceTo(0.02)
    st = demo._st(ctx)
    assert dw.PHASES[st.phase] == "reclose" and st.reclose == dw.UPPER_TAG and st.resume == (dw.LOWER, 1)
    assert st.goal["left_hand"][0] < drawer_tag(0.10)[0]  # in front of the upper drawer first
    # once the upper drawer shows closed again and the hand has backed off: the lower drawer
    demo.GetInputPort("tag_4.pose").FixValue(ctx, drawer_tag(0.0))
    st = ctx.get_mutable_abstract_state(0).get_mutable_value()
    st.step = 2
    front, _ = demo.drawer_front(cabinet, drawer_tag(0.0))
    ex, ey = demo._axes(cabinet)
    back = front + demo._push_y[0] * ey - dw.HAND_RADIUS * ex - dw.BACK_OFF * ex
    demo.GetInputPort("left_hand.pose_command").FixValue(ctx, np.r_[back, 1, 0, 0, 0])
    sim.AdvanceTo(0.04)
    st = demo._st(ctx)
    assert dw.PHASES[st.phase] == "lower" and st.step == 0 and st.resume is None
