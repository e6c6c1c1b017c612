"""Trial records: append-only, crash-tolerant, resumable; summaries and plots (common/trials.py)."""
import json

import numpy as np
import pytest

from common.errors import UserError
from common.trials import TrialLog, summarize, wilson_interval
from diagrams.tasks.dishwasher import drawer_summary
from diagrams.tasks.push import best_distance_over_time, plot_push, push_summary, success_by_time
from diagrams.tasks.reach import plot_reach, reach_summary


def _reach(seed, contact, err_m, success=None, **kw):
    return {"seed": seed, "error": None, "contact_enabled": contact, "placement_error_m": err_m,
            "success": contact and err_m < 0.08 if success is None else success, "fell": False,
            "inference_ms_median": 10.0 + seed, "wall_s": 2.0, **kw}


def test_log_appends_and_skips_recorded_seeds(tmp_path):
    log = TrialLog(tmp_path / "e" / "trials.jsonl")
    assert log.records() == [] and log.done_seeds() == set()
    for s in (3, 5):
        log.append(_reach(s, True, 0.02))
    assert log.done_seeds() == {3, 5}
    assert [r["seed"] for r in TrialLog(log.path).records()] == [3, 5]


def test_a_line_cut_short_by_a_crash_is_dropped_and_never_the_records_before(tmp_path):
    log = TrialLog(tmp_path / "trials.jsonl")
    log.append(_reach(1, True, 0.02))
    with open(log.path, "a") as f:
        f.write('{"seed": 2, "succ')  # the process died mid-write
    assert log.done_seeds() == {1}  # seed 2 will rerun
    log.append(_reach(2, False, 0.3))
    assert [r["seed"] for r in log.records()] == [1, 2]
    assert all(json.loads(line) for line in log.path.read_text().splitlines())


def test_a_corrupt_line_inside_the_log_is_an_error_naming_it(tmp_path):
    p = tmp_path / "trials.jsonl"
    p.write_text('{"seed": 1}\nnot json\n{"seed": 3}\n')
    with pytest.raises(UserError, match=r"trials.jsonl: line 2"):
        TrialLog(p).records()


def test_wilson_interval_brackets_the_rate_even_at_the_ends():
    lo, hi = wilson_interval(0, 30)
    assert lo == 0.0 and 0.08 < hi < 0.13
    lo, hi = wilson_interval(30, 30)
    assert hi == 1.0 and 0.87 < lo < 0.92
    lo, hi = wilson_interval(15, 30)
    assert lo < 0.5 < hi


def test_reach_summary_counts_errors_apart_and_errors_over_contact_trials():
    recs = [_reach(0, True, 0.01), _reach(1, True, 0.03), _reach(2, True, 0.05), _reach(3, True, 0.12),
            _reach(4, False, 0.40), {"seed": 5, "error": "RuntimeError: boom", "success": False, "wall_s": 1.0}]
    s = summarize(extra=reach_summary, records=recs)
    # a trial that raised is no outcome: counted apart, not as a failure
    assert s["trials"] == 5 and s["errors"] == 1 and s["contact_made"] == 4
    assert s["success_rate"] == pytest.approx(3 / 5, abs=1e-4)
    # placement error only over the 4 trials that made contact: 1, 3, 5, 12 cm
    assert s["placement_error_cm_median"] == pytest.approx(4.0)
    assert s["placement_error_cm_q1"] == pytest.approx(2.5)
    assert s["placement_error_cm_q3"] == pytest.approx(6.75)
    assert s["inference_ms_median"] == pytest.approx(12.0)


def test_push_curves_from_hand_made_traces():
    recs = [{"seed": 0, "error": None, "success": True, "success_time_s": 2.0,
             "overlap_distance_best": 0.2, "overlap_best_trace": [0.9, 0.5, 0.2]},
            {"seed": 1, "error": None, "success": False, "success_time_s": None,
             "overlap_distance_best": 0.6, "overlap_best_trace": [0.9, 0.8, 0.7, 0.6, 0.6]}]
    t, frac = success_by_time(recs, horizon=4.0)
    assert list(frac) == [0.0, 0.0, 0.5, 0.5, 0.5]
    t, med, q1, q3 = best_distance_over_time(recs, horizon=4.0)
    # the first trial ended at 2 s and keeps its last value (0.2)
    np.testing.assert_allclose(med, [0.9, 0.65, 0.45, 0.4, 0.4])
    assert np.all(q1 <= med) and np.all(med <= q3)
    s = summarize(extra=push_summary, records=recs)
    assert s["success_rate"] == 0.5 and s["overlap_distance_median"] == pytest.approx(0.4)


def test_plots_are_written(tmp_path):
    plot_reach({"flow:20/in": [_reach(0, True, 0.02), _reach(1, True, 0.04)],
                "supervised/in": [_reach(0, False, 0.3)]}, tmp_path / "reach.png")
    plot_push({"flow:20": [{"seed": 0, "success_time_s": 1.0, "overlap_best_trace": [0.5, 0.2]}]},
              tmp_path / "tbox.png", horizon=3.0)
    import matplotlib.image as mpimg

    # with the actual distance and the paper's final reading: the final-success bars beside
    trial = {"seed": 0, "error": None, "success_time_s": 1.0, "overlap_best_trace": [0.5, 0.2],
             "overlap_trace": [0.5, 0.2], "success_final": True}
    plot_push({"flow:20": [trial], "ddpm:100": [trial | {"success_final": False}]}, tmp_path / "tbox_final.png",
              horizon=3.0)
    for name in ("reach.png", "tbox.png", "tbox_final.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = mpimg.imread(tmp_path / name)
        assert img.shape[0] >= 200 and img.shape[1] >= 300     # a figure, not an empty canvas
        assert np.std(img[..., :3]) > 0.05                      # drawn: axes, boxes, curves
    # the bars' column widens the figure
    assert mpimg.imread(tmp_path / "tbox_final.png").shape[1] > mpimg.imread(tmp_path / "tbox.png").shape[1]
    # the data are drawn: other trials make another picture
    plot_reach({"flow:20/in": [_reach(0, True, 0.07), _reach(1, True, 0.01)],
                "supervised/in": [_reach(0, False, 0.3)]}, tmp_path / "other.png")
    assert not np.array_equal(mpimg.imread(tmp_path / "other.png"), mpimg.imread(tmp_path / "reach.png"))


def test_box_top_touch_from_hand_made_signals():
    from diagrams.tasks.push import box_top_touch_index

    T = 6
    box = np.tile([0.5, 0.0, 0.75, 1.0, 0.0, 0.0, 0.0], (T, 1))  # the body frame is on the bottom face
    away = np.tile([0.5, 0.5, 0.95], (T, 1))
    on_top = away.copy()
    on_top[4:] = [0.57, 0.0, 0.855]  # over the bar, 5 mm above its top at z = 0.85
    beside = np.tile([0.62, 0.0, 0.80], (T, 1))  # pushing the bar's face, below its top
    above = np.tile([0.57, 0.0, 0.90], (T, 1))  # over the bar, 5 cm above it
    assert box_top_touch_index("tbox", box, {"left_hand": away, "right_hand": on_top}) == 4
    assert box_top_touch_index("tbox", box, {"left_hand": beside, "right_hand": above}) is None
    yawed = np.tile([0.5, 0.0, 0.75, np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)], (T, 1))
    assert box_top_touch_index("tbox", yawed, {"h": np.tile([0.5, 0.07, 0.85], (T, 1))}) == 0
    assert box_top_touch_index("tbox", yawed, {"h": np.tile([0.57, 0.0, 0.85], (T, 1))}) is None


def test_support_use_measures_the_support_under_the_left_hands_far_pushes():
    from diagrams.tasks.push import support_use

    t = np.arange(10) * 0.5
    left = np.tile([0.45, 0.25, 0.78, 1.0, 0, 0, 0], (10, 1))
    left[4:8, 0] = 0.65  # beyond the unsupported reach from 2 s to 4 s
    on = np.array([0, 0, 0, 1, 1, 1, 0, 0, 1, 1], float)[:, None]  # on at 1.5 s and again at 4 s (the last sample lasts 0 s)
    use = support_use({"timestamp": t[:, None], "left_hand.pose_command": left, "right_hand.contact_state": on})
    assert use == {"left_far_s": 2.0, "far_reaches": 1, "far_reaches_supported": 1, "support_while_far": 0.5,
                   "support_on_s": 2.0, "supports_placed": 2}
    never = support_use({"timestamp": t[:, None], "left_hand.pose_command": np.tile(left[0], (10, 1)),
                         "right_hand.contact_state": np.ones((10, 1))})
    assert never["support_while_far"] is None and never["supports_placed"] == 1


def test_a_support_always_on_is_told_from_one_that_answers_the_far_reaches():
    """Counting supported far reaches cannot tell a support held on the whole trial from one
    put down for the reach; the time shares far and near can."""
    from diagrams.tasks.push import push_summary, support_time_shares

    always = {"sim_time_s": 300.0, "left_far_s": 30.0, "support_while_far": 1.0, "support_on_s": 300.0}
    answers = {"sim_time_s": 300.0, "left_far_s": 30.0, "support_while_far": 0.9, "support_on_s": 27.0 + 13.5}
    assert support_time_shares([always]) == {"support_on_while_far_fraction": 1.0,
                                             "support_on_while_near_fraction": 1.0}
    assert support_time_shares([answers]) == {"support_on_while_far_fraction": 0.9,
                                              "support_on_while_near_fraction": 0.05}
    # pooled by time, not averaged by trial; a trial with no far time adds only near time
    pooled = support_time_shares([answers, {"sim_time_s": 100.0, "left_far_s": 0.0,
                                            "support_while_far": None, "support_on_s": 0.0}])
    assert pooled["support_on_while_far_fraction"] == 0.9 and pooled["support_on_while_near_fraction"] == round(13.5 / 370, 4)
    assert support_time_shares([{"sim_time_s": 10.0}]) == {}   # records without the support's signals
    assert push_summary([answers | {"overlap_distance_best": 0.2}])["support_on_while_near_fraction"] == 0.05


def test_a_far_reach_beside_a_right_hand_push_is_not_one_the_left_hand_made_alone():
    from diagrams.tasks.push import push_summary, support_use
    from systems.push_model import SUPPORT_X, TWO_HAND_X

    t = np.arange(20) * 0.1
    left = np.tile([0.45, 0.25, 0.78, 1.0, 0, 0, 0], (20, 1))
    right = np.tile([0.35, -0.25, 0.78, 1.0, 0, 0, 0], (20, 1))
    left[2:6, 0] = 0.62                 # a reach alone, the support on: what the demonstrations do
    right[2:6, :2] = [SUPPORT_X, -0.3]
    left[10:14, 0] = 0.61               # a two-hand push: the right hand beside the left
    right[10:14, 0] = TWO_HAND_X + 0.05
    left[16:19, 0] = 0.60               # a reach alone without the support
    on = np.zeros((20, 1))
    on[2:6] = 1.0
    use = support_use({"timestamp": t[:, None], "left_hand.pose_command": left,
                       "right_hand.pose_command": right, "right_hand.contact_state": on})
    assert (use["far_reaches"], use["far_reaches_supported"]) == (3, 1)
    assert (use["far_reaches_alone"], use["far_reaches_alone_supported"]) == (2, 1)
    s = push_summary([{"overlap_distance_best": 0.2} | use, {"overlap_distance_best": 0.3} | use])
    assert (s["far_reaches_alone"], s["far_reaches_alone_supported"], s["far_reaches_alone_supported_fraction"]) == (4, 2, 0.5)


def test_a_far_reach_counts_as_supported_where_the_command_reaches_farthest():
    from diagrams.tasks.push import far_reaches, push_summary

    dt = np.full(20, 0.1)
    x = np.full(20, 0.5)
    x[2:6] = [0.6, 0.7, 0.65, 0.6]    # a reach, farthest at index 3
    x[9] = 0.7                        # 0.1 s beyond: jitter, not a reach
    x[12:18] = [0.6, 0.6, 0.62, 0.68, 0.6, 0.6]  # a reach, farthest at index 15
    on = np.zeros(20, bool)
    on[3:5] = True                    # the first reach had its support at its farthest
    on[12:14] = True                  # the second had it at its start only
    assert far_reaches(x, on, dt) == (2, 1)
    assert far_reaches(x, np.ones(20, bool), dt) == (2, 2)
    s = push_summary([{"overlap_distance_best": 0.4, "far_reaches": 2, "far_reaches_supported": 1},
                      {"overlap_distance_best": 0.2, "far_reaches": 2, "far_reaches_supported": 2},
                      {"overlap_distance_best": 0.3}])  # a record from before the count
    assert (s["far_reaches"], s["far_reaches_supported"], s["far_reaches_supported_fraction"]) == (4, 3, 0.75)


def test_every_study_names_a_report_section_that_exists():
    from apps.studies import STUDIES
    from apps.study_report import SECTIONS

    assert {s.sections for s in STUDIES.values()} - {None} <= set(SECTIONS)
    assert STUDIES["tbox"].sections == "push" and STUDIES["ubox"].sections == "shared"


def test_the_study_report_puts_each_arm_beside_the_paper():
    from apps.studies import ARMS, STUDIES
    from apps.study_report import report

    def summ(rate, med):
        return {"trials": 100, "success_rate": rate, "success_ci95": [rate - 0.05, min(1.0, rate + 0.05)],
                "placement_error_cm_median": med, "placement_error_cm_q1": med - 0.5,
                "placement_error_cm_q3": med + 0.5, "inference_ms_median": 12.0}

    summaries = {f"{a.sampler}/{d}": summ(0.9, 2.0) for a in ARMS for d in ("in", "out")}
    text = report(STUDIES["reach"], summaries, {"collect": {"wall_s": 10.0, "done": True}},
                  n_demo=86, n_trials=100, budget=STUDIES["reach"].budget)
    rows = [line for line in text.splitlines() if line.startswith("| Flow 20 steps | 12.0")]
    assert len(rows) == 1 and "99 %, 1.4 [1.0, 2.1]" in rows[0] and "78 %, 3.4 [1.9, 5.7]" in rows[0]
    # and every cell of the paper's table, with a verdict: 8 success rates, 8 medians
    cells = [line for line in text.splitlines() if line.count("|") == 7 and (" | success | " in line or
             " | placement error median cm | " in line)]
    assert len(cells) == 16, cells
    assert "| Flow 20 steps | in | success | 99 % | 90 % [85, 95] | **ours worse by 0.09** |" in text
    assert "| Supervised | out | success | 52 % | 90 % [85, 95] | ours better by 0.38 |" in text
    assert "90 % [85, 95]" in rows[0] and "2.0 [1.5, 2.5]" in rows[0]
    assert "| collect | 10.0 |" in text and "86 scripted demonstrations" in text
    assert "trained 4 epochs at batch 64, peak lr 0.001" in text


def test_the_study_report_checks_each_target_and_says_by_how_much_it_is_missed():
    from common.trials import wilson_interval
    from apps.studies import STUDIES
    from apps.study_report import check_target, report

    def summ(rate):
        return {"trials": 100, "success_rate": rate, "success_ci95": list(wilson_interval(round(100 * rate), 100))}

    summaries = {"flow:20/in": summ(0.95), "flow:20/out": summ(0.79), "ddim:20/out": summ(0.85),
                 "supervised/in": summ(0.95), "supervised/out": summ(0.40)}
    targets = {t.text: t for t in STUDIES["reach"].targets}
    _, v = check_target(targets["Flow 20 success in distribution ≥ 0.99 (the paper's)"], summaries)
    assert v == "**missed** by 0.04"  # 0.99 lies above 95/100's interval [0.89, 0.98]
    _, v = check_target(targets["Flow 20 success out of distribution ≥ 0.78 (the paper's)"], summaries)
    assert v.startswith("met (by +0.01") and "inside the 95 % interval" in v
    _, v = check_target(targets["Flow 20 ≥ DDIM 20 out of distribution"], summaries)
    assert v.startswith("**missed** by 0.06") and "overlap" in v
    _, v = check_target(targets["Supervised below Flow 20 in distribution"], summaries)
    assert v.startswith("**missed** by 0.00")  # equal rates: "below" is strict
    _, v = check_target(targets["Supervised below Flow 20 out of distribution"], summaries)
    assert v.startswith("met (by +0.39") and "apart" in v
    m, v = check_target(targets["Flow 20 success in distribution ≥ 0.99 (the paper's)"], {})
    assert v == "not measured"
    text = report(STUDIES["reach"], {k: s | {"inference_ms_median": 1.0} for k, s in summaries.items()} |
                  {f"{x}/{d}": summ(0.9) | {"inference_ms_median": 1.0} for x in ("ddpm:100", "ddim:20")
                   for d in ("in", "out") if f"{x}/{d}" not in summaries},
                  {"collect": {"wall_s": 5000.0}, "train flow": {"wall_s": 4000.0}},
                  n_demo=86, n_trials=100, budget=STUDIES["reach"].budget, notes=True)
    assert "| 9000 s (the stages' sum, over every rerun) | **missed** by 1800 s |" in text
    assert "[NOTES.md](NOTES.md)" in text


def test_the_ubox_study_reports_the_tbox_policy_alone_against_shared():
    from common.trials import wilson_interval
    from apps.studies import STUDIES, eval_name
    from apps.study_report import report

    spec = STUDIES["ubox"]
    auto, shared = spec.arms
    assert (auto.mode, shared.mode) == ("auto", "shared") and auto.method == shared.method == "flow"
    assert eval_name(auto, "in") != eval_name(shared, "in") and auto.key("in") != shared.key("in")

    def summ(wins, final):
        return {"trials": 20, "success_rate": wins / 20, "success_ci95": list(wilson_interval(wins, 20)),
                "success_rate_final": final / 20, "success_final_ci95": list(wilson_interval(final, 20)),
                "overlap_distance_median": 0.3, "inference_ms_median": 30.0}

    text = report(spec, {auto.key("in"): summ(3, 2), shared.key("in"): summ(16, 15)}, {}, n_demo=0, n_trials=20,
                  budget=spec.budget, checkpoints="results/tbox/checkpoints")
    assert "the tbox study's checkpoints (results/tbox/checkpoints)" in text and "demonstrations" not in text
    # both readings side by side; the target on the paper's (final)
    assert "| Autonomous | 30.0 (–) | 15 % [5, 36] | 10 % [3, 30] | 0.3 |" in text
    # the gain's target reads the trial records: without them it is not measured
    assert "| Shared above autonomous by ≥ 0.30 (final), Fisher one-sided p < 0.05 | – | not measured |" in text


def test_a_statistical_target_reads_the_trial_records_and_names_what_falls_short():
    from apps.studies import STUDIES
    from apps.study_report import check_target

    auto, shared = STUDIES["ubox"].arms
    gain = STUDIES["ubox"].targets[0]
    assert (gain.test, gain.gap) == ("fisher", 0.30)

    def recs(arm, wins, n, times=None):
        return [{"arm": arm.name, "sampler": arm.sampler, "mode": arm.mode, "distribution": "in", "error": None,
                 "success": k < wins, "success_final": k < wins, "sim_time_s": 300.0,
                 "success_time_s": (times or {}).get(k)} for k in range(n)]

    m, v = check_target(gain, {}, recs(auto, 2, 30) + recs(shared, 20, 30))
    assert m.startswith("20/30 vs 2/30 (+0.60), Fisher one-sided p = ") and v.startswith("met (by +0.60")
    _, v = check_target(gain, {}, recs(auto, 2, 30) + recs(shared, 10, 30))   # significant, but short of 0.30
    assert v == "**missed** (the gap +0.27 short of +0.30)"
    _, v = check_target(gain, {}, recs(auto, 0, 5) + recs(shared, 2, 5))      # big enough, not significant
    assert v.startswith("**missed** (p ") and "short" not in v
    errors = [r | {"error": "boom", "success_final": False} for r in recs(shared, 20, 30)]
    assert check_target(gain, {}, recs(auto, 2, 30) + errors)[1] == "not measured"  # errors are no outcomes

    import pytest

    from apps.studies import Target
    with pytest.raises(ValueError, match="test 'ttest'"):
        Target("x", "flow:20/in", "ddpm:100/in", test="ttest")
    with pytest.raises(ValueError, match="compares two evaluations"):
        Target("x", "flow:20/in", 0.7, test="fisher")

    tbox = {t.test: t for t in STUDIES["tbox"].targets}
    flow, ddpm = STUDIES["tbox"].arms[:2]
    fast = recs(flow, 20, 20, {k: 30.0 + k for k in range(20)})
    slow = recs(ddpm, 20, 20, {k: 150.0 + k for k in range(20)})
    m, v = check_target(tbox["logrank"], {}, fast + slow)
    assert v.startswith("met (p ") and "median [39.5, 159.5] s" in m
    _, v = check_target(tbox["logrank"], {}, recs(flow, 20, 20, {k: 150.0 + k for k in range(20)})
                        + recs(ddpm, 20, 20, {k: 30.0 + k for k in range(20)}))
    assert v.startswith("**missed** (p ")


def test_the_ubox_report_checks_the_shared_gain_and_the_supported_far_reaches():
    from apps.studies import STUDIES
    from apps.study_report import shared_sections

    spec = STUDIES["ubox"]
    auto, shared = spec.arms

    def recs(arm, wins, n, reaches=(0, 0)):
        return [{"arm": arm.name, "distribution": "in", "error": None, "success": k < wins,
                 "success_final": k < wins, "far_reaches": reaches[0], "far_reaches_supported": reaches[1]}
                for k in range(n)]

    records = recs(auto, 2, 30) + recs(shared, 20, 30, (3, 3))
    text = "\n".join(shared_sections(spec, {shared.key("in"): {"far_reaches": 90, "far_reaches_supported": 81,
                                                               "far_reaches_supported_fraction": 0.9}}, records))
    # the gain in words here; its verdict is the study's Target
    assert "20/30 vs 2/30 (+0.60)" in text and text.count("| met (") == 1
    text = "\n".join(shared_sections(spec, {shared.key("in"): {"far_reaches": 90, "far_reaches_supported": 18,
                                                               "far_reaches_supported_fraction": 0.2}},
                                     recs(auto, 2, 30) + recs(shared, 8, 30)))
    assert "8/30 vs 2/30 (+0.20)" in text and text.count("**missed**") == 1
    assert "right hand not pushing beside" not in text   # records without the count: no row
    use = {"far_reaches": 90, "far_reaches_supported": 18, "far_reaches_supported_fraction": 0.2,
           "far_reaches_alone": 20, "far_reaches_alone_supported": 18, "far_reaches_alone_supported_fraction": 0.9}
    text = "\n".join(shared_sections(spec, {shared.key("in"): use}, recs(auto, 2, 30) + recs(shared, 8, 30)))
    assert "| 18 of 20 = 0.90 | for the record |" in text and text.count("**missed**") == 1
    use |= {"support_on_while_far_fraction": 0.9, "support_on_while_near_fraction": 0.05}
    text = "\n".join(shared_sections(spec, {shared.key("in"): use}, recs(auto, 2, 30) + recs(shared, 8, 30)))
    assert "| 0.90 of the far time, 0.05 of the rest | for the record |" in text
    assert shared_sections(spec, {}, recs(auto, 2, 30)) == []  # one arm alone: nothing to compare


def test_a_study_in_rounds_brings_every_arm_along_together():
    from apps.studies import STUDIES
    from apps.experiment import eval_rounds

    assert eval_rounds(30, 10) == [10, 20, 30]
    assert eval_rounds(25, 10) == [10, 20, 25]
    assert eval_rounds(100, None) == [100] and eval_rounds(2, 10) == [2]
    assert STUDIES["tbox"].eval_round == 10 and STUDIES["reach"].eval_round is None


def test_each_round_of_an_arm_is_a_stage_of_its_own():
    """A stage done keeps its time, so one stage name for every round would count the first
    round's time alone: each later round is its own stage."""
    from apps.studies import STUDIES
    from apps.experiment import eval_rounds, eval_stage

    arm = STUDIES["tbox"].arms[0]
    rounds = eval_rounds(30, 10)
    assert [eval_stage(arm, "in", k, rounds) for k in rounds] == \
        ["eval flow20_in", "eval flow20_in to 20", "eval flow20_in to 30"]
    assert eval_stage(arm, "in", 100, [100]) == "eval flow20_in"


def test_a_study_resumed_from_committed_weights_does_not_train_again(tmp_path):
    """results/<task>/checkpoints holds weights and config, not the optimiser state: a
    checkpoint trained to the budget counts as trained; one short of it, or without its
    weights, does not (it is trained, or its training resumed)."""
    import json

    from apps.studies import CPU_BUDGET
    from apps.experiment import _trained

    ckpt = tmp_path / "flow"
    ckpt.mkdir()
    assert not _trained(ckpt, CPU_BUDGET)
    (ckpt / "config.json").write_text(json.dumps({"status": {"epochs_done": CPU_BUDGET.epochs}}))
    assert not _trained(ckpt, CPU_BUDGET)  # no weights
    (ckpt / "model.safetensors").write_bytes(b"weights")
    assert _trained(ckpt, CPU_BUDGET)
    (ckpt / "config.json").write_text(json.dumps({"status": {"epochs_done": CPU_BUDGET.epochs - 1}}))
    assert not _trained(ckpt, CPU_BUDGET)


def test_a_checkpoint_committed_mid_training_is_trained_again_and_not_evaluated(tmp_path):
    """Weights saved within an epoch and committed without their optimiser state (a fresh
    clone of a study stopped mid-training) are neither resumed nor evaluated by a study."""
    import json

    from apps.experiment import _drop_unresumable, _finished

    ckpt = tmp_path / "flow"
    ckpt.mkdir()
    (ckpt / "model.safetensors").write_bytes(b"weights")
    (ckpt / "config.json").write_text(json.dumps({"status": {"epochs_done": 0, "epochs_target": 1,
                                                             "batches_into_epoch": 40}}))
    assert not _finished(ckpt)
    (ckpt / "train_state.safetensors").write_bytes(b"state")
    assert not _drop_unresumable(ckpt) and (ckpt / "model.safetensors").is_file()  # resumable
    (ckpt / "train_state.safetensors").unlink()
    assert _drop_unresumable(ckpt) and not any(ckpt.iterdir())
    (ckpt / "model.safetensors").write_bytes(b"weights")
    (ckpt / "config.json").write_text(json.dumps({"status": {"epochs_done": 1, "epochs_target": 1}}))
    assert _finished(ckpt) and not _drop_unresumable(ckpt)  # finished weights are never removed


def test_a_stage_stopped_part_way_keeps_its_wall_time_and_a_done_one_is_not_rerun_timed(tmp_path):
    """A study stopped mid-stage (Ctrl-C at a session's end) records the time that stage ran,
    not done; the rerun adds its own time to it."""
    import json
    import time

    from apps.stages import Stages

    def stopped():
        time.sleep(0.2)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Stages(tmp_path).run("eval flow20_in", stopped)
    first = json.loads((tmp_path / "stages.json").read_text())["eval flow20_in"]
    assert first["done"] is False and first["wall_s"] >= 0.15  # stored to 0.1 s
    assert Stages(tmp_path).run("eval flow20_in", lambda: time.sleep(0.2) or 7) == 7
    second = json.loads((tmp_path / "stages.json").read_text())["eval flow20_in"]
    assert second["done"] is True and second["wall_s"] >= first["wall_s"] + 0.15
    # a rerun of a stage already done (it only finds its work there) keeps the stage's time
    assert Stages(tmp_path).run("eval flow20_in", lambda: time.sleep(0.2) or 8) == 8
    assert json.loads((tmp_path / "stages.json").read_text())["eval flow20_in"] == second


def test_a_stage_stopped_by_sigterm_keeps_its_wall_time(tmp_path):
    """`kill PID` stops a study running in the background (which ignores Ctrl-C) the same
    way: the stage's time is recorded, and SIGTERM's handler is restored afterwards."""
    import json
    import os
    import signal
    import time

    from apps.stages import Stages

    before = signal.getsignal(signal.SIGTERM)

    def killed():
        time.sleep(0.2)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # not reached: the signal interrupts the stage

    with pytest.raises(KeyboardInterrupt):
        Stages(tmp_path).run("eval flow20_in", killed)
    entry = json.loads((tmp_path / "stages.json").read_text())["eval flow20_in"]
    assert entry["done"] is False and 0.15 <= entry["wall_s"] < 4
    assert signal.getsignal(signal.SIGTERM) == before


def test_time_to_success_test_finds_the_faster_arm_and_counts_failures_as_censored():
    from common.trials import time_to_success_test

    never = {"success_time_s": None, "sim_time_s": 300.0}
    fast = [{"success_time_s": t} for t in (10, 20, 30, 40, 50, 60)] + [never] * 2
    slow = [{"success_time_s": t} for t in (100, 150, 200)] + [never] * 5
    f = time_to_success_test(fast, slow, 300.0)
    assert f["p_one_sided"] < 0.05 and f["median_s"] == [35.0, 150.0] and f["successes"] == [6, 3]
    assert time_to_success_test(slow, fast, 300.0)["p_one_sided"] > 0.5     # the other way round
    assert time_to_success_test(fast, [never] * 4, 300.0)["p_one_sided"] is None


def test_fisher_test_one_and_two_sided():
    from common.trials import fisher_test

    a = [{"success": True}] * 8 + [{"success": False}] * 2
    b = [{"success": True}] * 2 + [{"success": False}] * 8
    f = fisher_test(a, b)
    assert f["successes"] == [8, 2] and f["p_one_sided"] < 0.05 and f["p_two_sided"] < 0.05
    assert fisher_test(b, a)["p_one_sided"] > 0.9
    # a tiny p stays a number a report can print, never a rounded 0.0
    wins, losses = [{"success": True}] * 20, [{"success": False}] * 20
    assert 0.0 < fisher_test(wins, losses)["p_one_sided"] < 1e-6


def test_the_difference_of_two_rates_has_newcombe_s_interval():
    from common.trials import difference_interval, fisher_test

    # Newcombe (1998), Table II: 56/70 against 48/80, his method 10
    lo, hi = difference_interval(56, 70, 48, 80)
    assert (round(lo, 4), round(hi, 4)) == (0.0524, 0.3339)
    assert difference_interval(10, 10, 0, 10)[1] == 1.0 and difference_interval(0, 10, 10, 10)[0] == -1.0
    lo, hi = difference_interval(5, 10, 5, 10)
    assert lo == -hi and 0.3 < hi < 0.5    # equal rates: symmetric about 0, wide at 10 trials
    a = [{"success": True}] * 56 + [{"success": False}] * 14
    b = [{"success": True}] * 48 + [{"success": False}] * 32
    assert fisher_test(a, b)["difference_ci95"] == [0.052, 0.334]


def test_comparable_rates_need_their_difference_s_interval_inside_the_margin():
    """"Comparable" is met only where the trials show it: no significant difference at 10
    trials a side is not enough; the same rates at 100 a side are; an interval apart from 0
    refutes it."""
    from apps.study_report import _push_statements

    def arm(wins, n):
        return [{"success": True, "success_final": True, "success_time_s": 50.0}] * wins + \
            [{"success": False, "success_final": False, "success_time_s": None}] * (n - wins)

    def verdict(flow, ddpm):
        line = next(x for x in _push_statements(flow, ddpm, [], arm(1, len(flow))) if "comparable" in x)
        return line.rsplit("|", 2)[1].strip()

    assert verdict(arm(8, 10), arm(7, 10)).startswith("**missed** (not shown: the interval reaches beyond ±0.15")
    assert verdict(arm(80, 100), arm(78, 100)) == "met (the interval inside ±0.15)"
    assert verdict(arm(95, 100), arm(45, 100)) == "**missed** (they differ: the interval excludes 0)"


def test_the_push_report_counts_the_boxes_lost_after_a_success_and_tests_the_arms():
    from apps.studies import STUDIES
    from apps.study_report import held_section

    spec = STUDIES["tbox"]
    flow, ddpm, ddim, sup = spec.arms

    def recs(arm, held, lost, never):
        one = {"arm": arm.name, "distribution": "in", "error": None}
        return ([one | {"success": True, "success_final": True}] * held
                + [one | {"success": True, "success_final": False}] * lost
                + [one | {"success": False, "success_final": False}] * never)

    records = recs(flow, 19, 1, 0) + recs(ddpm, 8, 10, 2) + recs(ddim, 15, 3, 2) + recs(sup, 3, 2, 15)
    text = "\n".join(held_section(spec, records))
    assert "| Flow 20 steps | 20 | 1 | 0.05 [0.01, 0.24] | – |" in text
    assert "| DDPM 100 steps | 18 | 10 | 0.56 [0.34, 0.75] |" in text   # never-successes not counted
    assert "| Supervised | 5 | 2 | 0.40" in text
    assert "10 of 18 lost against 3 of 18" in text
    # the two samplers of one checkpoint also act after different latencies: the report says so
    assert "each acting 178 and 39 ms after its observation" in text
    # the p's are the trials': DDPM loses more than Flow, significantly at these counts
    p_ddpm = float(text.split("| DDPM 100 steps | 18 | 10 | 0.56 [0.34, 0.75] | ")[1].split(" |")[0])
    assert p_ddpm < 0.01


def test_marginally_above_means_above_by_no_more_than_the_margin():
    from apps.study_report import _marginally

    assert _marginally(0.05) == (True, "by +0.05") and _marginally(0.0)[0]
    assert _marginally(-0.02) == (False, "below, by -0.02")
    assert _marginally(0.50) == (False, "above by +0.50: more than marginal, beyond 0.15")


def test_push_summary_gives_both_readings():
    recs = [{"seed": 0, "error": None, "success": True, "success_final": False, "overlap_distance_best": 0.2,
             "success_time_s": 30.0, "box_top_touched": True},
            {"seed": 1, "error": None, "success": True, "success_final": True, "overlap_distance_best": 0.1,
             "success_time_s": 50.0, "box_top_touched": False}]
    s = summarize(extra=push_summary, records=recs)
    assert s["success_rate"] == 1.0 and s["success_rate_final"] == 0.5 and s["box_top_stops"] == 1
    assert s["success_time_s_median"] == 40.0


def test_a_push_miss_is_named_by_the_part_of_the_final_error_that_leaves_the_box_farthest():
    from diagrams.tasks.push import final_error, miss_causes, push_summary
    from systems.push_model import _pose7

    target = np.array([0.58, 0.02, 0.0])
    cases = {"beyond": [0.03, 0.002, 0.5], "short": [-0.03, 0.002, 0.5], "aside": [0.002, -0.03, 0.5],
             "turned": [0.002, 0.002, 8.0]}
    for cause, (dx, dy, dyaw) in cases.items():
        for shape in ("tbox", "ubox"):
            box = target + [dx, dy, np.radians(dyaw)]
            e = final_error(shape, _pose7(box), _pose7(target))
            assert e["dominant"] == cause, (shape, cause, e)
            assert e["error"] == [round(dx, 4), round(dy, 4), round(dyaw, 2)]
    recs = [{"final_miss": None}, {"final_miss": "beyond"}, {"final_miss": "beyond"}, {"final_miss": "box_top"},
            {"success": True}]   # the last from before the field: not counted
    assert miss_causes(recs) == {"recorded": 4, "misses": 3, "beyond": 2, "short": 0, "aside": 0, "turned": 0,
                                 "fell": 0, "box_top": 1}
    assert miss_causes([{"success": True}]) == {}
    assert push_summary([{"overlap_distance_best": 0.5, "final_miss": "short"}])["misses"]["short"] == 1


def test_each_change_of_the_box_distance_is_put_to_the_hand_that_pushed():
    from diagrams.tasks.push import pushes_by_hand, pushes_summary
    from systems.push_model import _pose7

    # 3 s at 100 Hz: the left hand pushes the box onto the target (x 0.54 -> 0.58), the right
    # hand then pushes it 4 cm beyond; in the last second the right hand presses on its support
    t = np.arange(300) / 100.0
    x = np.interp(t, [0.0, 1.0, 1.2, 2.0, 3.0], [0.54, 0.58, 0.58, 0.62, 0.62])
    target = _pose7(np.array([0.58, 0.0, 0.0]))
    push = lambda on: np.where(on[:, None], [0, 0, 0, 10.0, 0, 0], 0.0)  # noqa: E731
    frames = {"timestamp": t[:, None], "truth.box.pose": np.array([_pose7(np.array([xi, 0.0, 0.0])) for xi in x]),
              "truth.target.pose": np.tile(target, (300, 1)),
              "left_hand.wrench_measured": push(t < 1.0), "right_hand.wrench_measured": push((t >= 1.2)),
              "right_hand.contact_state": (t >= 2.0)[:, None].astype(float)}
    out = pushes_by_hand("tbox", frames)
    change = out["distance_change_by_hand"]
    assert change["left_hand"][0] > 0.5 and change["left_hand"][1] == 0.0
    assert change["right_hand"][1] > 0.5 and change["right_hand"][0] == 0.0
    assert change["both"] == [0.0, 0.0] and change["neither"] == [0.0, 0.0]   # the support is no push
    assert out["left_target_by"] == ["right_hand"]
    frames["right_hand.wrench_measured"] = push(t >= 5.0)   # nobody pushed: the change is nobody's
    assert pushes_by_hand("tbox", frames)["distance_change_by_hand"]["neither"][1] > 0.5
    s = pushes_summary([out, out, {"success": True}])
    assert s["recorded"] == 2 and s["left_target_by"]["right_hand"] == 2
    assert s["raised"]["right_hand"] == round(2 * change["right_hand"][1], 3)


def test_the_push_reports_count_the_misses_by_cause():
    from apps.studies import STUDIES
    from apps.study_report import misses_section, pushes_section

    spec = STUDIES["ubox"]
    auto, shared = spec.arms
    m = {"recorded": 30, "misses": 20, "beyond": 15, "short": 2, "aside": 1, "turned": 2, "fell": 0, "box_top": 0}
    text = "\n".join(misses_section(spec, {shared.key("in"): {"misses": m}}))
    assert "| Shared autonomy | 20 of 30 | 15 (0.75) | 2 (0.10) | 1 (0.05) | 2 (0.10) | 0 (0.00) | 0 (0.00) |" in text
    assert auto.name not in text   # an arm whose records carry no causes has no row
    assert misses_section(spec, {}) == []
    p = {"recorded": 10, "lowered": {"left_hand": 6.9, "right_hand": 0.4, "both": 0.0, "neither": 0.0},
         "raised": {"left_hand": 0.2, "right_hand": 5.1, "both": 0.0, "neither": 0.0},
         "left_target_by": {"left_hand": 0, "right_hand": 3, "both": 0, "neither": 0}}
    text = "\n".join(pushes_section(spec, {shared.key("in"): {"pushes": p}}, hands={"left_hand": "L", "right_hand": "R"}))
    assert "| Shared autonomy | 10 | 6.90, 0.20 | 0.40, 5.10 | 0.00, 0.00 | 0, 3, 0 |" in text


def test_the_dishwasher_record_says_whether_the_support_was_on_while_the_left_hand_reached_down():
    from diagrams.tasks.dishwasher import LOW_REACH_Z, support_under_low_reach

    # 10 s at 100 Hz: the left hand up at the upper drawer, then down at the lower one from 6 s;
    # the support goes on at 5 s (placed before the reach down) or at 8 s (late)
    t = np.arange(1000) / 100.0
    left = np.zeros((1000, 7))
    left[:, 2] = np.where(t < 6.0, 0.66, LOW_REACH_Z - 0.1)
    for placed, share in ((5.0, 1.0), (8.0, 0.5)):
        frames = {"timestamp": t[:, None], "left_hand.pose_command": left,
                  "right_hand.contact_state": (t >= placed)[:, None].astype(float)}
        use = support_under_low_reach(frames)
        assert use["left_low_s"] == pytest.approx(4.0, abs=0.011)   # the last sample's dt is 0
        assert use["support_while_low"] == pytest.approx(share, abs=0.005)
        assert use["support_first_on_s"] == placed and use["support_on_s"] == pytest.approx(10.0 - placed, abs=0.011)
    frames["right_hand.contact_state"] = np.zeros((1000, 1))
    assert support_under_low_reach(frames)["support_first_on_s"] is None
    left[:, 2] = 0.66   # never reached down: no share
    assert support_under_low_reach(frames)["support_while_low"] is None
    s = drawer_summary([{"left_low_s": 4.0, "support_while_low": 1.0}, {"left_low_s": 2.0, "support_while_low": 0.25},
                        {"left_low_s": 0.0, "support_while_low": None}])
    assert s["support_while_low"] == 0.75


def test_dishwasher_summary_counts_pulls_that_came_apart():
    def rec(seed, success, pulled, lower=0.003, scripted=True):
        r = {"seed": seed, "error": None, "success": success, "success_lenient": True,
             "upper_open_m": 0.001, "lower_open_m": lower, "upper_closed_s": 10.0, "lower_closed_s": 30.0,
             "upper_reopen_peak_s": 15.0 if pulled else None}
        return r | ({"pulls_started_s": [13.0 if pulled else None]} if scripted else {})
    s = summarize(extra=drawer_summary, records=[rec(0, True, True), rec(1, False, True, 0.015), rec(2, True, False)])
    assert (s["pull_came"], s["pull_never_came"], s["reclosed_after_pull"]) == (2, 1, 1)
    assert s["final_opening_mm_max"] == 15.0 and s["success_rate_lenient"] == 1.0
    assert s["both_closed_s_median"] == 30.0
    # an undisturbed evaluation has no pull to count, not "20 pulls that never came"
    s = summarize(extra=drawer_summary, records=[rec(k, True, False, scripted=False) for k in range(3)])
    assert "pull_came" not in s and "reclosed_after_pull" not in s
    # records from before pulls_started_s: a pull is read from the opening's timeline
    old = [rec(0, True, True, scripted=False) | {"left_hand_gap_at_reopen_m": 0.1}, rec(1, True, False, scripted=False)]
    s = summarize(extra=drawer_summary, records=old)
    assert (s["pull_came"], s["pull_never_came"]) == (1, 1)


def test_the_reach_summary_says_how_the_platform_choice_relates_to_the_scene():
    def rec(seed, platform, offset):
        return _reach(seed, True, 0.02, platform=platform, scene={"reach_platforms": [offset, 0.0, 0.0]})
    coupled = [rec(0, 1, -0.02), rec(1, 0, 0.03), rec(2, 1, -0.01), rec(3, 0, 0.01)]
    assert summarize(extra=reach_summary, records=coupled)["offset_rule_agreement"] == 1.0
    free = [rec(0, 0, -0.02), rec(1, 0, 0.03), rec(2, 1, -0.01), rec(3, 1, 0.01)]
    s = summarize(extra=reach_summary, records=free)
    assert s["offset_rule_agreement"] == 0.5 and s["right_fraction"] == 0.5 and s["choice_trials"] == 4


def test_a_budget_with_restarts_trains_each_total_in_turn_resuming(monkeypatch):
    import policies.train
    from apps.studies import Budget
    from apps.experiment import _train_job

    b = Budget(epochs=12, batch_size=64, lr=1e-3, restarts=(1, 4))
    assert b.stages(0) == [1, 4, 12] and b.stages(2) == [4, 12] and b.stages(12) == []
    calls = []
    monkeypatch.setattr(policies.train, "train", lambda **kw: calls.append(kw) or {"epochs": kw["epochs"]})
    job = dict(dataset="d", method="ddpm", out="o", epochs=b.stages(0), batch_size=64, train_config={"lr": 1e-3},
               device="cpu", resume=False, diffusion_config={"prediction": "epsilon"})
    assert _train_job(job) == {"epochs": 12}
    assert [(c["epochs"], c["resume"], c["diffusion_config"]) for c in calls] == \
        [(1, False, {"prediction": "epsilon"}), (4, True, None), (12, True, None)]
    calls.clear()   # a study stopped 2 epochs into the run: on to 4, then 12
    _train_job(job | {"epochs": b.stages(2), "resume": True})
    assert [(c["epochs"], c["resume"], c["diffusion_config"]) for c in calls] == [(4, True, None), (12, True, None)]


def test_a_study_report_counts_the_round_s_seeds_only_each_at_its_latest_record(tmp_path):
    """While a later round runs, one arm's log holds trials beyond the round: the report
    compares the arms on the round's seeds alone, and a retried trial once (its latest
    record, not its error)."""
    from apps.studies import EVAL_SEED_BASE, STUDIES, eval_name
    from apps.experiment import round_records
    from common.trials import TRIALS_FILE, TrialLog

    spec = STUDIES["ubox"]
    auto, shared = spec.arms
    base = EVAL_SEED_BASE["in"]
    log = TrialLog(tmp_path / "evals" / eval_name(auto, "in") / TRIALS_FILE)
    for s in range(base, base + 12):   # two trials into the next round
        log.append({"seed": s, "error": None, "success": False})
    log = TrialLog(tmp_path / "evals" / eval_name(shared, "in") / TRIALS_FILE)
    log.append({"seed": base, "error": "RuntimeError: boom"})
    for s in range(base, base + 10):
        log.append({"seed": s, "error": None, "success": True})
    records = round_records(spec, tmp_path, 10)
    by_arm = {a.name: sorted(r["seed"] for r in records if r["arm"] == a.name) for a in spec.arms}
    assert by_arm == {auto.name: list(range(base, base + 10)), shared.name: list(range(base, base + 10))}
    assert all(r["error"] is None for r in records)


def test_a_stage_killed_outright_keeps_its_time_up_to_its_last_heartbeat(tmp_path):
    """SIGKILL (a session's hard end) runs no handler: the heartbeat has written the stage's
    time so far, not done, and a rerun adds its own."""
    import json
    import multiprocessing as mp
    import os
    import signal
    import time

    ctx = mp.get_context("spawn")
    child = ctx.Process(target=_stage_that_runs_forever, args=(str(tmp_path),))
    child.start()
    path = tmp_path / "stages.json"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if path.is_file() and json.loads(path.read_text()).get("eval flow20_in", {}).get("wall_s", 0) >= 0.4:
            break
        time.sleep(0.05)
    os.kill(child.pid, signal.SIGKILL)
    child.join()
    entry = json.loads(path.read_text())["eval flow20_in"]
    assert entry["done"] is False and entry["wall_s"] >= 0.4

    from apps.stages import Stages

    assert Stages(tmp_path).run("eval flow20_in", lambda: 5) == 5
    after = json.loads(path.read_text())["eval flow20_in"]
    assert after["done"] is True and after["wall_s"] >= entry["wall_s"]


def _stage_that_runs_forever(out: str) -> None:
    import time
    from pathlib import Path

    from apps.stages import Stages

    Stages(Path(out), heartbeat_s=0.1).run("eval flow20_in", lambda: time.sleep(600))
