"""A study's REPORT.md and plots, from its summaries and its labelled trial records.

The paper-style table beside the paper's figures, the study's own checks (`SECTIONS`: the
T-box's statements of the paper, the U-box's shared autonomy), how the trials fail, the
targets met or missed (`check_target`, with Fisher's and the log-rank test where a target
asks for one) and the stages' wall times (docs/evaluation.md §The study).
"""
from __future__ import annotations

import os
import platform
import typing
from pathlib import Path

from apps.studies import COMPARABLE_MARGIN, NOTES_FILE, SIGNIFICANCE, SUPPORTED_REACHES, Arm, Budget, Study, Target
from common import trials as T
from diagrams.tasks import get_task
from policies.methods import paper_latency_s


def _arm_records(records: list, arm: Arm, dist: str = "in") -> list:
    return [r for r in records if r.get("arm") == arm.name and r.get("distribution") == dist
            and r.get("error") is None]


def _verdict(ok: bool | None, detail: str) -> str:
    """None: a figure reported beside the checked ones, not a check."""
    if ok is None:
        return detail
    return f"met ({detail})" if ok else f"**missed** ({detail})"


def push_sections(spec: Study, summaries: dict, records: list) -> list[str]:
    """The T-box's readings of success side by side, and the paper's statements (§IV-B)
    checked on the records: Flow and diffusion comparable, both above supervised, Flow
    marginally above, Flow faster and with less spread."""
    flow, ddpm, ddim, sup = (_arm_records(records, a) for a in spec.arms)
    lines = ["## Success, both readings", "",
             "*Best so far*: the best overlap distance within the 300 s below 0.3 (this project's "
             "earlier reading). *Final* (**the paper's**, \"final success rate (distance < 0.3) "
             "after 300 s\"): the distance at the trial's end below 0.3, in a trial that the "
             "stopping rule (a fall, the box's top touched) did not end.", "",
             "| method | trials | best so far | final (the paper's) | box-top stops | time to success, median [IQR] s "
             "| far reaches of the left hand alone with the support on |",
             "|---|---|---|---|---|---|---|"]
    for arm in spec.arms:
        s = summaries.get(arm.key("in")) or {}
        fin = (f"{100 * s['success_rate_final']:.0f} % [{100 * s['success_final_ci95'][0]:.0f}, "
               f"{100 * s['success_final_ci95'][1]:.0f}]") if "success_rate_final" in s else "–"
        tts = (f"{s['success_time_s_median']} [{s['success_time_s_iqr']}]"
               if s.get("success_time_s_median") is not None else "–")
        lines.append(f"| {arm.name} | {s.get('trials', 0)} | {_fmt_rate(s) if s.get('success_rate') is not None else '–'} "
                     f"| {fin} | {s.get('box_top_stops', '–')} | {tts} | {_reaches(s, 'far_reaches_alone')} |")
    lines += ["", "The demonstrations put the support down for every far reach of the left hand alone "
              "(docs/evaluation.md §Shared autonomy): the share a policy that learnt it comes near."]
    lines += ["", *misses_section(spec, summaries),
              *pushes_section(spec, summaries, hands={"left_hand": "the policy's left hand", "right_hand": "its right"})]
    if not (flow and ddpm and sup):
        return lines
    return lines + held_section(spec, records) + _push_statements(flow, ddpm, ddim, sup)


def _p_more(k1: int, n1: int, k2: int, n2: int) -> float:
    """Fisher's one-sided p that k1 of n1 is a larger share than k2 of n2."""
    return T.fisher_counts(k1, n1, k2, n2)["p_one_sided"]


def held_section(spec: Study, records: list) -> list[str]:
    """Of the trials whose best distance came below 0.3, how many ended above it (the box
    lost after a success): where the two readings part, each arm against the first (Flow),
    and DDPM-100 against DDIM-20, the stochastic and the deterministic sampler of one
    checkpoint (which also act after different latencies)."""
    won = {a.name: [r for r in _arm_records(records, a) if r.get("success") and "success_final" in r]
           for a in spec.arms}
    lost = {k: sum(not r["success_final"] for r in v) for k, v in won.items()}
    first = spec.arms[0].name
    lines = ["## Boxes lost after a success", "",
             "Of each arm's trials that brought the box within 0.3 (best so far), those that ended "
             "beyond it, where the paper's reading fails.", "",
             "| arm | brought within 0.3 | lost by 300 s | lost fraction [95 %] "
             f"| loses more than {first}: Fisher one-sided p |", "|---|---|---|---|---|"]
    for arm in spec.arms:
        n, k = len(won[arm.name]), lost[arm.name]
        lo, hi = T.wilson_interval(k, n)
        vs = (str(_p_more(k, n, lost[first], len(won[first])))
              if arm.name != first and n and won[first] else "–")
        lines.append(f"| {arm.name} | {n} | {k} | " + (f"{k / n:.2f} [{lo:.2f}, {hi:.2f}]" if n else "–") + f" | {vs} |")
    ddpm, ddim = (a.name for a in spec.arms if a.sampler.startswith(("ddpm:", "ddim:")))
    if won[ddpm] and won[ddim]:
        p = _p_more(lost[ddpm], len(won[ddpm]), lost[ddim], len(won[ddim]))
        sampler = {a.name: a.sampler for a in spec.arms}
        waits = [paper_latency_s(sampler[name]) * 1e3 for name in (ddpm, ddim)]
        lines += ["", f"{ddpm} against {ddim}, one checkpoint sampled stochastically and deterministically, "
                      f"each acting {waits[0]:.0f} and {waits[1]:.0f} ms after its observation (the paper's "
                      f"inference times, policies.methods.paper_latency_s): so the two differ in both. "
                      f"{lost[ddpm]} of {len(won[ddpm])} lost against {lost[ddim]} of {len(won[ddim])}, "
                      f"Fisher one-sided p = {p}."]
    return lines + [""]


def misses_section(spec: Study, summaries: dict) -> list[str]:
    """How each arm's trials missed on the paper's reading (diagrams/tasks/push.MISS_CAUSES)."""
    rows = [(arm, (summaries.get(arm.key("in")) or {}).get("misses")) for arm in spec.arms]
    if not any(m for _, m in rows):
        return []
    lines = ["## How the trials miss, on the paper's reading", "",
             "Each miss by the part of the box's final error that alone leaves it farthest from the "
             "target: *beyond* it in x (away from the robot: the hands push only away, and the far "
             "sides lie beyond their reach, so no push brings it back), *short* of it in x, *aside* "
             "in y, *turned* in yaw; *fell* and *box top* are the stopping rule's.", "",
             "| arm | misses | beyond | short | aside | turned | fell | box top |", "|---|---|---|---|---|---|---|---|"]
    for arm, m in rows:
        if not m:
            continue
        share = lambda c: f"{m[c]} ({m[c] / m['misses']:.2f})" if m["misses"] else "0"  # noqa: E731
        lines.append(f"| {arm.name} | {m['misses']} of {m['recorded']} | {share('beyond')} | {share('short')} "
                     f"| {share('aside')} | {share('turned')} | {share('fell')} | {share('box_top')} |")
    return lines + [""]


def pushes_section(spec: Study, summaries: dict, *, hands: dict) -> list[str]:
    """Whose pushes brought the box nearer and whose took it away (push.pushes_by_hand);
    `hands` names who drives each hand in this study."""
    rows = [(arm, (summaries.get(arm.key("in")) or {}).get("pushes")) for arm in spec.arms]
    if not any(p for _, p in rows):
        return []
    lines = ["## Whose pushes moved the box", "",
             "The overlap distance read every 0.1 s, each change put to the hands pushing then (a measured "
             f"force above 2 N, the right hand's not while it supports): {hands['left_hand']} and "
             f"{hands['right_hand']}. Summed over the trials: how far each pusher lowered the distance and "
             "how far it raised it, and how often its push took the box from within 0.3 of the target to beyond.", "",
             "| arm | trials | left hand: lowered, raised | right hand: lowered, raised | both: lowered, raised "
             "| took it from within 0.3 to beyond: left, right, both |", "|---|---|---|---|---|---|"]
    for arm, p in rows:
        if not p:
            continue
        pair = lambda h: f"{p['lowered'][h]:.2f}, {p['raised'][h]:.2f}"  # noqa: E731
        out = p["left_target_by"]
        lines.append(f"| {arm.name} | {p['recorded']} | {pair('left_hand')} | {pair('right_hand')} | {pair('both')} "
                     f"| {out['left_hand']}, {out['right_hand']}, {out['both']} |")
    return lines + [""]


def _reaches(s: dict, kind: str) -> str:
    """'supported of all = share' of a summary's far reaches of `kind`, or '–'."""
    if s.get(f"{kind}_supported_fraction") is None:
        return "–"
    return f"{s[kind + '_supported']} of {s[kind]} = {s[kind + '_supported_fraction']:.2f}"


def _comparable(lo: float, hi: float) -> tuple[bool, str]:
    """(met, in words) of two rates called comparable, from their difference's 95 % interval
    [lo, hi]: met inside ±COMPARABLE_MARGIN; refuted where it excludes 0; else not shown."""
    if -COMPARABLE_MARGIN <= lo and hi <= COMPARABLE_MARGIN:
        return True, f"the interval inside ±{COMPARABLE_MARGIN:.2f}"
    if lo > 0 or hi < 0:
        return False, "they differ: the interval excludes 0"
    return False, f"not shown: the interval reaches beyond ±{COMPARABLE_MARGIN:.2f} (more trials narrow it)"


def _marginally(gap: float) -> tuple[bool, str]:
    """(met, in words) of one rate "marginally above" another by `gap`: above, and by no more
    than the comparable margin (a larger gap says more than the paper does)."""
    if gap < 0:
        return False, f"below, by {gap:+.2f}"
    if gap > COMPARABLE_MARGIN:
        return False, f"above by {gap:+.2f}: more than marginal, beyond {COMPARABLE_MARGIN:.2f}"
    return True, f"by {gap:+.2f}"


def _push_statements(flow: list, ddpm: list, ddim: list, sup: list) -> list[str]:
    """The paper's T-box statements, each met or missed, by how much, on the paper's reading
    where the records carry it."""
    key = "success_final" if all("success_final" in r for r in flow + ddpm + sup) else "success"
    rates = lambda f: f"{f['successes'][0] / f['trials'][0]:.2f} vs {f['successes'][1] / f['trials'][1]:.2f}"  # noqa: E731
    fd, fs, ds = T.fisher_test(flow, ddpm, key), T.fisher_test(flow, sup, key), T.fisher_test(ddpm, sup, key)
    gap = fd["successes"][0] / fd["trials"][0] - fd["successes"][1] / fd["trials"][1]
    lo, hi = fd["difference_ci95"]
    tt = T.time_to_success_test(flow, ddpm, 300.0)
    p_fast, iqr = tt.get("p_one_sided"), tt.get("iqr_s")
    rows = [(f"Flow and DDPM-100 comparable (their difference's 95 % interval within ±{COMPARABLE_MARGIN:.2f})",
             f"{rates(fd)}, difference {gap:+.2f} [{lo:+.2f}, {hi:+.2f}], Fisher two-sided p = {fd['p_two_sided']}",
             *_comparable(lo, hi)),
            ("Flow above supervised", f"{rates(fs)}, Fisher one-sided p = {fs['p_one_sided']}",
             fs["p_one_sided"] < SIGNIFICANCE, f"p {fs['p_one_sided']} against {SIGNIFICANCE}"),
            ("DDPM-100 above supervised", f"{rates(ds)}, Fisher one-sided p = {ds['p_one_sided']}",
             ds["p_one_sided"] < SIGNIFICANCE, f"p {ds['p_one_sided']} against {SIGNIFICANCE}"),
            ("Flow marginally above DDPM-100", rates(fd), *_marginally(gap)),
            ("Flow faster than DDPM-100 (log-rank, failures censored at 300 s)",
             f"median {tt.get('median_s')} s, one-sided p = {p_fast}", p_fast is not None and p_fast < SIGNIFICANCE,
             f"p {p_fast} against {SIGNIFICANCE}"),
            ("Flow's time to success less spread", f"IQR {iqr} s (Flow, DDPM-100)",
             bool(iqr) and iqr[0] < iqr[1], "the interquartile ranges")]
    if ddim:
        dd = T.fisher_test(ddpm, ddim, key)
        d_gap = dd["successes"][0] / dd["trials"][0] - dd["successes"][1] / dd["trials"][1]
        rows.append(("DDPM-100 marginally above DDIM-20", rates(dd), *_marginally(d_gap)))
    reading = "the paper's final" if key == "success_final" else "the best-so-far"
    return [f"## The paper's statements (§IV-B), on {reading} reading", "",
            "| statement | measured | verdict |", "|---|---|---|",
            *[f"| {text} | {measured} | {_verdict(ok, detail)} |" for text, measured, ok, detail in rows], ""]


def shared_sections(spec: Study, summaries: dict, records: list) -> list[str]:
    """The U-box's claim (§IV-C) on the records: shared autonomy succeeds where the policy
    alone fails, because the policy adds the right-hand support that lets the operator's
    left hand reach far. Success per arm with Fisher's test, and the operator's far reaches
    (beyond the left hand's unsupported reach) made with the support on."""
    auto, shared = (_arm_records(records, a) for a in spec.arms)
    if not (auto and shared):
        return []
    key = "success_final" if all("success_final" in r for r in auto + shared) else "success"
    f = T.fisher_test(shared, auto, key)
    gap = f["successes"][0] / f["trials"][0] - f["successes"][1] / f["trials"][1]
    use = summaries.get(spec.arms[1].key("in")) or {}
    frac = use.get("far_reaches_supported_fraction")
    reading = "the paper's final" if key == "success_final" else "the best-so-far"
    # the gain is the study's Target (its verdict in the Targets table); here, for the words
    rows = [("Shared autonomy succeeds where the policy alone fails",
             f"{f['successes'][0]}/{f['trials'][0]} vs {f['successes'][1]}/{f['trials'][1]} ({gap:+.2f}), "
             f"Fisher one-sided p = {f['p_one_sided']}", None, "the Targets below give the verdict"),
            (f"The operator's far reaches made with the support on ≥ {SUPPORTED_REACHES}",
             f"{use.get('far_reaches_supported', '–')} of {use.get('far_reaches', '–')} far reaches",
             frac is not None and frac >= SUPPORTED_REACHES,
             "no far reach recorded" if frac is None else f"{frac:.2f}")]
    if use.get("support_on_while_far_fraction") is not None:   # a support always on passes the count too
        rows.append(("The support on while the operator's left hand is far, against the rest of the time",
                     f"{use['support_on_while_far_fraction']:.2f} of the far time, "
                     f"{use.get('support_on_while_near_fraction', 0.0):.2f} of the rest", None, "for the record"))
    alone = use.get("far_reaches_alone_supported_fraction")
    if alone is not None:   # beside the target: the reaches with no right-hand push beside them
        rows.append(("Of them, those with the policy's right hand not pushing beside: with the support on",
                     _reaches(use, "far_reaches_alone"), None, "for the record"))
    return [f"## Shared autonomy against the policy alone (§IV-C), on {reading} reading", "",
            "| statement | measured | verdict |", "|---|---|---|",
            *[f"| {text} | {measured} | {_verdict(ok, detail)} |" for text, measured, ok, detail in rows], "",
            *misses_section(spec, summaries),
            *pushes_section(spec, summaries, hands={"left_hand": "the left hand is the operator's (in the shared arm)",
                                                    "right_hand": "the right the policy's"})]


SECTIONS = {"push": push_sections, "shared": shared_sections}  # Study.sections


def plots(spec: Study, root: Path, records: list[dict]) -> None:
    """<task>_<distribution>.png beside the report: the task's plot of the labelled records."""
    for dist in spec.distributions:
        evals = {a.name: [r for r in records if r["arm"] == a.name and r["distribution"] == dist]
                 for a in spec.arms}
        plot = get_task(spec.task).plot
        if plot is not None:
            plot(evals, root / f"{spec.task}_{dist}.png")


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{os.cpu_count()} CPU cores ({cpu}), {platform.system()} {platform.release()}"


def _fmt_err(s: dict) -> str:
    if s.get("placement_error_cm_median") is None:
        return "–"
    return (f"{s['placement_error_cm_median']:.1f} [{s['placement_error_cm_q1']:.1f}, "
            f"{s['placement_error_cm_q3']:.1f}]")


def _fmt_rate(s: dict) -> str:
    lo, hi = s["success_ci95"]
    return f"{100 * s['success_rate']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def _overlap(a: dict, b: dict) -> bool:
    return a["success_ci95"][0] <= b["success_ci95"][1] and b["success_ci95"][0] <= a["success_ci95"][1]


def _reading(s: dict | None, final: bool) -> dict | None:
    """A summary as a target reads it: its final-reading rate in place of the best-so-far."""
    if s is None or not final:
        return s
    if "success_rate_final" not in s:
        return None
    return s | {"success_rate": s["success_rate_final"], "success_ci95": s["success_final_ci95"]}


def _records_of(key: str, records: list) -> list:
    """The labelled trial records (round_records) of the eval whose summary key is `key`,
    errors left out."""
    def key_of(r):   # the key the record's arm has (Arm.key)
        return Arm(r.get("arm", ""), "", r.get("sampler", ""), r.get("mode", "auto")).key(r.get("distribution", ""))
    return [r for r in records if key_of(r) == key and r.get("error") is None]


def check_target(t: Target, summaries: dict, records: typing.Optional[list] = None,
                 *, horizon: float = 300.0) -> tuple[str, str]:
    """(the measured figures, the verdict) of target `t`: met or missed, by how much, and
    whether 95 % intervals separate what is compared; a statistical target (`t.test`) reads
    its p on the round's trial records (`horizon`: where a trial that never succeeded is
    censored)."""
    if t.test is not None:
        return _check_test(t, summaries, records or [], horizon)
    a = _reading(summaries.get(t.lhs), t.final)
    b = _reading(summaries.get(t.rhs), t.final) if isinstance(t.rhs, str) else None
    if a is None or a.get("success_rate") is None or (isinstance(t.rhs, str) and (b is None or b.get("success_rate") is None)):
        return "–", "not measured"
    if b is None:
        margin = a["success_rate"] - float(t.rhs)
        measured = _fmt_rate(a)
        inside = a["success_ci95"][0] <= float(t.rhs) <= a["success_ci95"][1]
        note = "; the threshold lies inside the 95 % interval" if inside else ""
    else:
        margin = a["success_rate"] - b["success_rate"]
        measured = f"{_fmt_rate(a)} vs {_fmt_rate(b)}"
        note = "; the 95 % intervals overlap" if _overlap(a, b) else "; the 95 % intervals are apart"
    met = t.clears(margin)
    verdict = f"met (by {margin:+.2f}{note})" if met else f"**missed** by {abs(margin - t.gap):.2f}{note}"
    return measured, verdict


def _check_test(t: Target, summaries: dict, records: list, horizon: float) -> tuple[str, str]:
    a, b = _records_of(t.lhs, records), _records_of(t.rhs, records)
    if not (a and b):
        return "–", "not measured"
    if t.test == "logrank":
        tt = T.time_to_success_test(a, b, horizon)
        p = tt.get("p_one_sided")
        measured = f"median {tt.get('median_s')} s, IQR {tt.get('iqr_s')} s, one-sided p = {p}"
        if p is None:
            return measured, "not measured (an arm without a success)"
        return measured, (f"met (p {p})" if p < SIGNIFICANCE else f"**missed** (p {p} against {SIGNIFICANCE})")
    key = "success_final" if t.final else "success"
    f = T.fisher_test(a, b, key)
    margin = f["successes"][0] / f["trials"][0] - f["successes"][1] / f["trials"][1]
    measured = (f"{f['successes'][0]}/{f['trials'][0]} vs {f['successes'][1]}/{f['trials'][1]} "
                f"({margin:+.2f}), Fisher one-sided p = {f['p_one_sided']}")
    short = [] if t.clears(margin) else [f"the gap {margin:+.2f} short of {t.gap:+.2f}" if t.gap else f"by {margin:+.2f}"]
    if f["p_one_sided"] >= SIGNIFICANCE:
        short.append(f"p {f['p_one_sided']} against {SIGNIFICANCE}")
    return measured, (f"met (by {margin:+.2f}, p {f['p_one_sided']})" if not short
                      else f"**missed** ({'; '.join(short)})")


def _targets_section(spec: Study, summaries: dict, stages: dict, notes: bool,
                     records: typing.Optional[list] = None) -> list[str]:
    horizon = get_task(spec.task).trial_horizon_s
    lines = ["## Targets", "", "| target | measured | verdict |", "|---|---|---|"]
    for t in spec.targets:
        measured, verdict = check_target(t, summaries, records, horizon=horizon)
        lines.append(f"| {t.text} | {measured} | {verdict} |")
    if spec.wall_budget_s is not None:
        wall = sum(v["wall_s"] for v in stages.values())
        over = wall - spec.wall_budget_s
        verdict = "met" if over <= 0 else f"**missed** by {over:.0f} s"
        lines.append(f"| the whole study ≤ {spec.wall_budget_s:.0f} s of wall time | {wall:.0f} s "
                     f"(the stages' sum, over every rerun) | {verdict} |")
    if notes:
        lines += ["", f"Why a target is missed, as measured: [{NOTES_FILE}]({NOTES_FILE})."]
    return lines + [""]


def _rate_verdict(paper: float, s: dict) -> str:
    """The paper's success rate against ours and its 95 % interval, in words."""
    lo, hi = s["success_ci95"]
    if lo - 1e-9 <= paper <= hi + 1e-9:
        return "inside our interval"
    diff = s["success_rate"] - paper
    return f"ours better by {diff:.2f}" if diff > 0 else f"**ours worse by {-diff:.2f}**"


def _error_verdict(paper: float, s: dict) -> str:
    """The paper's placement-error median against ours and its 95 % interval, in words."""
    lo, hi = s.get("placement_error_cm_median_ci95") or (None, None)
    ours = s.get("placement_error_cm_median")
    if ours is None or lo is None:
        return "not measured"
    if lo - 1e-9 <= paper <= hi + 1e-9:
        return "inside our interval"
    diff = ours - paper
    return f"ours better (lower) by {-diff:.1f} cm" if diff < 0 else f"**ours worse by {diff:.1f} cm**"


def paper_cells_section(spec: Study, summaries: dict) -> list[str]:
    """Every cell of the paper's table (success rate and placement-error median, per method
    and distribution): the paper's figure, ours with its 95 % interval, a verdict in words."""
    lines = ["## The paper's table, cell by cell", "",
             "Our 95 % intervals: Wilson's for a success rate, the distribution-free order-statistic "
             "interval for a median (over the trials that made contact).", "",
             "| method | distribution | figure | paper | ours [95 %] | verdict |", "|---|---|---|---|---|---|"]
    for arm in spec.arms:
        for dist in spec.distributions:
            p, s = spec.paper.get(arm.name, {}).get(dist), summaries.get(arm.key(dist))
            if p is None or s is None or s.get("success_rate") is None:
                continue
            lines.append(f"| {arm.name} | {dist} | success | {100 * p[0]:.0f} % | {_fmt_rate(s)} | "
                         f"{_rate_verdict(p[0], s)} |")
            ci = s.get("placement_error_cm_median_ci95") or (None, None)
            ours = "–" if ci[0] is None else f"{s['placement_error_cm_median']:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"
            lines.append(f"| {arm.name} | {dist} | placement error median cm | {p[1]} | {ours} | "
                         f"{_error_verdict(p[1], s)} |")
    return lines + [""]


def failures_section(spec: Study, summaries: dict) -> list[str]:
    """How each method's failed trials failed (diagrams/tasks/reach.reach_failure_modes)."""
    lines = ["## How each method fails", "",
             "A failure is *between* the platforms when the ball lies more than a quarter of the gap "
             "from both centres along the line joining them (the two modes averaged), *beside* one "
             "when it is nearer one platform but beyond the 8 cm of success (imprecision), *no "
             "contact* when no support was made (or the trial fell or raised).", "",
             "| method | distribution | failures | between | beside one | no contact |", "|---|---|---|---|---|---|"]
    for arm in spec.arms:
        for dist in spec.distributions:
            f = (summaries.get(arm.key(dist)) or {}).get("failures")
            if not f:
                continue
            n = f["failures"]
            frac = lambda k: f"{f[k]} ({f[k] / n:.2f})" if n else "0"  # noqa: E731
            unknown = f"; {f['unknown']} recorded without the contact's place" if f.get("unknown") else ""
            lines.append(f"| {arm.name} | {dist} | {n} | {frac('between')} | {frac('beside')} | "
                         f"{frac('no_contact')}{unknown} |")
    return lines + ["", *choice_section(spec, summaries)]


def choice_section(spec: Study, summaries: dict) -> list[str]:
    """Each method's platform choice against the scene: the demonstrations choose either
    platform whatever the scene, and a policy that learnt that agrees with the scene rule
    "right when the platforms' offset is below 0" about half the time."""
    rows = [(arm.name, dist, s) for arm in spec.arms for dist in spec.distributions
            if "offset_rule_agreement" in (s := summaries.get(arm.key(dist)) or {})]
    if not rows:
        return []
    return ["## Which platform each method chooses", "",
            "Over the trials that made contact: the share on the right platform, and the share whose "
            "platform is the one the scene rule \"right when the platforms' first coordinate is below 0\" "
            "predicts (the earlier demonstrator's coupling; about 0.5 for a choice independent of the scene).", "",
            "| method | distribution | right | agreement with the scene rule | trials |", "|---|---|---|---|---|",
            *[f"| {name} | {dist} | {s['right_fraction']:.2f} | {s['offset_rule_agreement']:.2f} | "
              f"{s['choice_trials']} |" for name, dist, s in rows], ""]


def _what_ran(spec: Study, n_demo: int, n_trials: int, budget: Budget, checkpoints: str | None) -> str:
    if spec.checkpoints_of:
        return (f"`python run.py experiment {spec.task}`: the {spec.checkpoints_of} study's checkpoints "
                f"({checkpoints or 'its checkpoints folder'}), {n_trials} trials per arm and distribution, "
                f"each arm on the same seeds. Machine: {_machine()}.")
    return (f"`python run.py experiment {spec.task}`: {n_demo} scripted demonstrations, "
            f"{n_trials} trials per method and distribution; every method trained "
            f"{budget.epochs} epoch{'s' if budget.epochs != 1 else ''} at batch {budget.batch_size}, peak lr {budget.lr:g}"
            + (f", stopped and resumed at {', '.join(map(str, budget.restarts))} epochs (the budget curve's recipe, "
               "each resume restarting the lr schedule)" if budget.restarts else "")
            + f". Machine: {_machine()}.")


def report(spec: Study, summaries: dict, stages: dict, *, n_demo: int, n_trials: int,
           budget: Budget, notes: bool = False, checkpoints: str | None = None,
           records: typing.Optional[list] = None) -> str:
    """REPORT.md: the paper-style table beside the paper's figures, the plots, the stages;
    with the trial records, the study's statistical checks (Study.sections)."""
    lines = [f"# The {spec.task} study", "", _what_ran(spec, n_demo, n_trials, budget, checkpoints),
             "Success rates carry their 95 % Wilson interval in brackets.", ""]
    done = [s.get("trials", 0) for s in summaries.values()]
    if done and min(done) < n_trials:
        count = str(min(done)) if min(done) == max(done) else f"{min(done)}–{max(done)}"
        lines[-1:] = [f"**In progress**: {count} of the {n_trials} trials per method "
                      "so far; the same command continues the study.", ""]
    dists = spec.distributions
    # a study with the paper's table (the reach) shows placement errors beside it, the others
    # the best overlap distance
    reach = bool(spec.paper)
    head = "| method | inference ms (paper) | " + " | ".join(
        f"success {d} | placement error cm {d} | paper {d}" if reach else
        f"success {d}, best so far | success {d}, final (the paper's) | best overlap distance median {d}"
        for d in dists) + " |"
    lines += [head, "|" + "---|" * (2 + 3 * len(dists))]
    for arm in spec.arms:
        paper = spec.paper.get(arm.name, {})
        cells = [arm.name]
        ms = [summaries[arm.key(d)].get("inference_ms_median") for d in dists]
        cells.append(f"{ms[0]} ({paper.get('ms', '–')})")
        for d in dists:
            s = summaries[arm.key(d)]
            cells.append(_fmt_rate(s))
            if reach:
                cells.append(_fmt_err(s))
                p = paper.get(d)
                cells.append(f"{100 * p[0]:.0f} %, {p[1]} [{p[2]}, {p[3]}]" if p else "–")
            else:
                final = _reading(s, True)
                cells += [_fmt_rate(final) if final and final.get("success_rate") is not None else "–",
                          str(s.get("overlap_distance_median"))]
        lines.append("| " + " | ".join(cells) + " |")
    if spec.paper:
        lines += ["", *paper_cells_section(spec, summaries)]
    if records and spec.sections is not None:
        lines += ["", *SECTIONS[spec.sections](spec, summaries, records)]
    if any((s or {}).get("failures") for s in summaries.values()):
        lines += failures_section(spec, summaries)
    lines += ["", *_targets_section(spec, summaries, stages, notes, records),
              *[f"![{spec.task} {d}]({spec.task}_{d}.png)" for d in dists], "",
              "## Stages", "", "| stage | wall s |", "|---|---|"]
    lines += [f"| {k} | {v['wall_s']} |" for k, v in stages.items()]
    return "\n".join(lines) + "\n"
