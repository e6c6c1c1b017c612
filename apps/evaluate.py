"""`run.py eval`: a policy's trials on a task, recorded one by one, summarised and plotted.

Trial k uses seed B + k, which fixes the scene draw and the policy's own sampling noise (each
from its own stream of the seed, common/random_streams.py), so any trial can be rerun exactly
(`sim --mode auto --seed S` reruns it live). Each method's inference takes effect after the
paper's inference time of that method (policies.methods.paper_latency_s; `--latency-ms`
another, as an ablation), a fixed figure so that a seed reruns a trial exactly on the
machine kind that ran it; the measured compute time is recorded apart, as inference_ms
(apps/modes.prepare_trial_policy, which `sim` shares). A trial ends
when the task's rule says its outcome is decided (diagrams/tasks/), else at the task's
horizon. Trials run in local worker processes, or as Ray tasks on a running cluster; the
parent alone appends each finished trial to `trials.jsonl`, so a rerun on the same directory
skips the trials already recorded (common/trials.py, docs/evaluation.md).

`--mode shared` runs shared autonomy without a person: the task's scripted demonstrator is the
operator and drives the left hand, the policy the rest (diagrams/commanders.scripted_operator,
docs/evaluation.md §Shared autonomy).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import sys
import time
import traceback
from pathlib import Path

import numpy as np
from tqdm import tqdm
from tqdm.contrib.logging import logging_redirect_tqdm

from apps.modes import check_latency_s, prepare_trial_policy
from common.errors import UserError, optional_import
from common.io import check_output_dir, read_json_object, recorded_path, refuse_foreign_output
from common import metrics, trials as T
from common.pool import map_loops
from diagrams.scenario import tag_ids
from diagrams.tasks import get_task
from policies.stitching import ContactHysteresis

log = logging.getLogger("eval")

CHECK_PERIOD = 0.5  # s of simulated time between two looks at the trial-end rule
EVAL_FILE = "eval.json"  # what the directory's trials are trials of
MODES = ("auto", "shared")  # the policy alone, or with the scripted operator's left hand

_POLICIES: dict = {}  # per process: a loaded policy per (checkpoint, sampler)


def _policy(path: str, sampler: str | None):
    from policies.inference import load_policy  # torch only where a trial runs

    key = (path, sampler)
    if key not in _POLICIES:
        _POLICIES[key] = load_policy(path, sampler=sampler)
    return _POLICIES[key]


def run_trial(*, task: str, policy: str, sampler: str | None, distribution: str, seed: int,
              mode: str = "auto", max_duration: float | None = None,
              tau_min: float | None = None, scenario: str | None = None,
              latency_s: float | None = None) -> dict:
    """One trial; returns its record. An exception inside it becomes a failed record with
    its error, so one bad trial never ends an evaluation."""
    wall0 = time.perf_counter()
    try:
        record = _run_trial(task=task, policy=policy, sampler=sampler, distribution=distribution,
                            seed=seed, mode=mode, max_duration=max_duration, tau_min=tau_min,
                            scenario_file=scenario, latency_s=latency_s)
        return record | {"wall_s": round(time.perf_counter() - wall0, 2)}
    except Exception as e:  # noqa: BLE001 — recorded, not swallowed: the record carries it
        log.warning("trial seed %d failed: %s", seed, traceback.format_exc(limit=3))
        return {"seed": seed, "task": task, "success": False, "fell": None,
                "error": f"{type(e).__name__}: {e}", "wall_s": round(time.perf_counter() - wall0, 2)}


def trial_commander(spec, scenario, seed: int, pol, *, mode: str, hysteresis, latency: float):
    """The commander of a trial: the policy alone (auto), or the policy and the task's
    scripted operator on the left hand (shared); each inference takes effect `latency`
    simulated s after it starts."""
    from diagrams.commanders import policy_commander, scripted_operator, shared_commander

    if mode == "shared":
        return shared_commander(pol, scripted_operator(spec, scenario, seed), hysteresis=hysteresis,
                                latency=latency)
    return policy_commander(pol, hysteresis=hysteresis, latency=latency)


def trial_loop(*, task: str, policy: str, sampler: str | None, distribution: str, seed: int,
               mode: str = "auto", horizon: float, tau_min: float | None = None,
               scenario_file: str | None = None, latency_s: float | None = None):
    """The closed loop of one trial (diagrams.loop_builder.Loop), as `run_trial` simulates it:
    the trial's scene and the policy's noise drawn from `seed`, the scenario lasting `horizon`
    simulated seconds (a scripted operator's timeout: the trial's end), the policy's
    inference latency the paper's unless `latency_s` (apps/modes.prepare_trial_policy)."""
    from diagrams.loop_builder import build_loop

    spec = get_task(task)
    scenario = trial_scenario(task, scenario_file)
    scenario.random_seed = seed
    scenario.distribution = distribution
    scenario.simulation_duration = horizon
    pol = _policy(policy, sampler)
    latency = prepare_trial_policy(pol, seed, latency_s)
    hysteresis = None if tau_min is None else ContactHysteresis(tau_min=tau_min)
    return build_loop(scenario, seed=seed, add_commander=trial_commander(
        spec, scenario, seed, pol, mode=mode, hysteresis=hysteresis, latency=latency))


def _run_trial(*, task, policy, sampler, distribution, seed, mode, max_duration, tau_min,
               scenario_file=None, latency_s=None) -> dict:
    from apps.simulator_tools import release_diagram

    spec = get_task(task)
    horizon = spec.trial_horizon_s if max_duration is None else min(max_duration, spec.trial_horizon_s)
    loop = trial_loop(task=task, policy=policy, sampler=sampler, distribution=distribution, seed=seed,
                      mode=mode, horizon=horizon, tau_min=tau_min, scenario_file=scenario_file,
                      latency_s=latency_s)
    try:
        return _simulate_trial(loop, spec, horizon, seed=seed, task=task, mode=mode)
    finally:
        release_diagram(loop.diagram)   # a worker runs many trials: free each one's loop


def _simulate_trial(loop, spec, horizon: float, *, seed: int, task: str, mode: str) -> dict:
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(loop.diagram)
    simulator.Initialize()
    root = simulator.get_context()
    pulls = loop.parts.station.GetSubsystemByName("drawer_disturbance") if loop.parts.scenario.disturbances else None
    ended_by = "horizon"
    t = 0.0
    while t < horizon - 1e-9:
        t = min(horizon, t + CHECK_PERIOD)
        simulator.AdvanceTo(t)
        # views, not copies: the rule reads the whole trial so far every CHECK_PERIOD
        seen = loop.recorder.frames(root, copy=False)
        # a scripted disturbance may still come after the outcome looks decided (a pull
        # 3 s after a drawer closed): decided only once every pull has let go
        if spec.decided(seen) and (pulls is None or pulls.all_done(pulls.GetMyContextFromRoot(root))):
            ended_by = "decided"
            break
    frames = loop.recorder.frames(root)
    runner = loop.commands.systems["policy"]
    ms = runner.inference_ms(runner.GetMyContextFromRoot(root))
    record = {"seed": seed, "task": task, "mode": mode, "error": None, "ended_by": ended_by,
              "fell": metrics.fell_recorded(frames),
              "sim_time_s": round(float(root.get_time()), 3),
              "inferences": len(ms),
              "inference_ms_median": round(float(np.median(ms)), 2) if ms else None,
              "latency_s": runner.latency_s,
              "scene": scene_record(loop.parts.scenario, seed)}
    if pulls is not None:   # when each scripted pull began (None: it never came)
        started = pulls.GetOutputPort("disturbance.pull_started").Eval(pulls.GetMyContextFromRoot(root))
        record["pulls_started_s"] = [round(float(x), 2) if x >= 0 else None for x in started]
    return record | spec.record(frames)


def scene_record(scenario, seed: int) -> dict:
    """The trial's scene draws (diagrams.station.SampleScene): model or effector -> offset."""
    from diagrams.station import SampleScene

    return {name: [round(float(x), 6) for x in np.ravel(v)] for name, v in SampleScene(scenario, seed).items()}


def trial_scenario(task: str, scenario_file: str | None = None):
    """The scenario of a trial: the task's own, or `scenario_file` (a variant of the same
    task, e.g. the dishwasher's disturbance trial)."""
    from diagrams.scenario import load_scenario

    return load_scenario(task=task, filename=scenario_file)  # refuses another task's file


def _worker(job: dict) -> dict:
    return run_trial(**job)


def _eval_meta(task, policy, sampler, distribution, mode) -> dict:
    """What an evaluation directory's trials are trials of. The policy is named by its path
    relative to its checkout (for people) and identified by its weights' sha256 (the same
    checkpoint moved or on another machine is the same evaluation)."""
    from policies import lerobot_peer
    from policies.checkpoint import MODEL  # the weights file of a checkpoint directory

    weights = Path(policy.removeprefix(lerobot_peer.PREFIX)) / MODEL  # LeRobot's is named alike
    digest = hashlib.sha256(weights.read_bytes()).hexdigest() if weights.is_file() else None
    return {"task": task, "policy": _policy_label(policy), "policy_sha256": digest,
            "sampler": sampler, "distribution": distribution, "mode": mode}


def _policy_label(policy: str) -> str:
    """A policy as records name it: a checkpoint directory relative to its checkout, with its
    `lerobot:` prefix kept; a name that is no path (a baseline) as given."""
    from policies import lerobot_peer

    bare = policy.removeprefix(lerobot_peer.PREFIX)
    if not Path(bare).exists():
        return policy
    return policy[:len(policy) - len(bare)] + recorded_path(bare)


def _scenario_meta(scenario: str | None) -> dict:
    """The scenario file of an evaluation that does not run the task's own: its path (a label)
    and its content's digest (what identifies it). Nothing for the task's own file, so the
    directories of earlier evaluations stay valid."""
    if scenario is None:
        return {}
    return {"scenario": recorded_path(scenario),
            "scenario_sha256": hashlib.sha256(Path(scenario).read_bytes()).hexdigest()}


def _latency_meta(latency_s: float | None) -> dict:
    """An evaluation's inference latency when it is not the paper's (--latency-ms); nothing
    otherwise, so the directories of earlier evaluations stay valid."""
    return {} if latency_s is None else {"latency_s": float(latency_s)}


IDENTITY_EXEMPT = ("policy", "scenario")  # labels: the digests identify the policy and scenario


def _check_meta(out: Path, meta: dict) -> None:
    """A directory holds the trials of one evaluation: never mix two evaluations' records."""
    path = out / EVAL_FILE
    if path.is_file():
        old = read_json_object(path, "evaluation metadata")
        diff = {k: (old.get(k), v) for k, v in meta.items()
                if k not in IDENTITY_EXEMPT and old.get(k) != v}
        if diff:
            raise UserError(f"--out {str(out)!r} holds the trials of another evaluation "
                            f"({', '.join(f'{k} {a!r}, not {b!r}' for k, (a, b) in diff.items())}): "
                            "expected a new directory or the same evaluation (nothing was run)")
    else:
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(meta, indent=1) + "\n")


def _run_jobs(jobs: list[dict], *, workers: int, ray: str | None):
    """Yields each finished trial's record, in the order they finish."""
    if ray:
        yield from _run_on_ray(jobs, ray)
        return
    yield from map_loops(_worker, jobs, workers=workers, ordered=False)


def _require_ray():
    return optional_import("ray", "--ray needs Ray: pip install 'talos-multisupport[cluster]' (nothing was run)")


def _run_on_ray(jobs: list[dict], address: str):
    ray = _require_ray()
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_trial)
    pending = [remote.remote(**job) for job in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def evaluate(*, task: str, policy: str, sampler: str | None = None, trials: int,
             distribution: str = "in", seed_base: int = 0, workers: int = 1,
             ray: str | None = None, out: str | None = None, mode: str = "auto",
             max_duration: float | None = None, tau_min: float | None = None,
             scenario: str | None = None, latency_s: float | None = None) -> dict:
    """Runs the trials of seeds seed_base … seed_base + trials − 1 that `out` lacks, then
    writes `summary.json` and the plot; returns the summary. `max_duration` caps each trial
    (simulated s) below the task's horizon, for quick looks; it is part of what `out` records.
    `scenario`: a scenario file of the task to run instead of the task's own (recorded with
    its digest, so two variants never share a directory). `latency_s`: every inference's
    simulated latency instead of the paper's for the sampler (an ablation; recorded, so that
    its trials never share a directory with the paper's latency)."""
    spec = get_task(task)
    if scenario is not None:
        trial_scenario(task, scenario)  # refused before anything runs
    if mode not in MODES:
        raise UserError(f"--mode {mode!r}: expected one of {', '.join(MODES)}")
    if mode == "shared" and spec.demonstrator is None:   # refused before anything runs
        from diagrams.commanders import scripted_operator

        scripted_operator(spec, None, 0)   # raises: the operator is the task's demonstrator
    if trials < 1:
        raise UserError(f"--trials must be ≥ 1, got {trials}")
    if latency_s is not None:
        check_latency_s(latency_s)
    if workers < 1:
        raise UserError(f"--workers must be ≥ 1, got {workers}")
    if ray:
        _require_ray()
    pol = _policy(policy, sampler)   # method, sampler, config and weights, before any trial
    pol.check_compatible(tag_ids(trial_scenario(task, scenario)), task_name=spec.policy_of or task,
                         against=f"--task {task}")
    if out is None:
        out = default_out(task, policy, sampler, distribution, seed_base, mode, latency_s)
    check_output_dir(out, "--out")
    refuse_foreign_output(out, "--out")
    out_dir = Path(out)
    trial_log = T.TrialLog(out_dir / T.TRIALS_FILE)
    done = trial_log.done_seeds()     # a damaged log is refused before anything is written
    _check_meta(out_dir, _eval_meta(task, policy, sampler, distribution, mode) | {"max_duration": max_duration, "tau_min": tau_min}
                | _scenario_meta(scenario) | _latency_meta(latency_s))
    wall_before = _previous_wall_s(out_dir)   # a damaged summary is refused before any trial
    seeds = list(range(seed_base, seed_base + trials))
    jobs = [dict(task=task, policy=policy, sampler=sampler, distribution=distribution, seed=s,
                 mode=mode, max_duration=max_duration, tau_min=tau_min,
                 scenario=None if scenario is None else os.path.abspath(scenario), latency_s=latency_s)
            for s in seeds if s not in done]
    if len(jobs) < trials:
        log.info("%s already holds %d of the %d trials; running the other %d",
                 out, trials - len(jobs), trials, len(jobs))
    wall0 = time.perf_counter()
    bar = tqdm(total=trials, initial=trials - len(jobs), desc=f"eval {task}", unit="trial",
               file=sys.stderr, disable=not sys.stderr.isatty())
    with bar, logging_redirect_tqdm():   # log lines print above the bar, never over it
        for record in _run_jobs(jobs, workers=workers, ray=ray):
            if not trial_log.append(record):
                log.info("trial seed %d: recorded meanwhile by another process; kept that record", record["seed"])
            bar.update(1)
            log.info("trial seed %d: %s", record["seed"], ", ".join(
                f"{k} {v}" for k, v in record.items()
                if k in ("success", "error", "fell", "ended_by", "sim_time_s", "wall_s",
                         "placement_error_m", "overlap_distance_best")))
    records = trial_log.of_seeds(seeds)
    errors = [r["seed"] for r in records if r.get("error") is not None]
    if errors:
        log.warning("%d trial(s) raised (seeds %s): recorded as errors, not outcomes; a rerun "
                    "retries them", len(errors), ", ".join(map(str, errors[:10])))
    summary = {"task": task, "sampler": sampler or _policy_default_sampler(policy),
               "distribution": distribution, "mode": mode, "policy": _policy_label(policy),
               "seed_base": seed_base, "out": recorded_path(out_dir)} | _scenario_meta(scenario) \
        | _latency_meta(latency_s) \
        | T.summarize(records, extra=spec.trial_summary)
    # the commands that ran to a summary, summed (a rerun with nothing left adds ~0); an
    # interrupted command's trials count only in trials_wall_s
    summary["wall_s"] = round(wall_before + time.perf_counter() - wall0, 1)
    (out_dir / T.SUMMARY_FILE).write_text(json.dumps(summary, indent=1) + "\n")
    if spec.plot is not None:
        spec.plot({arm_label(summary): records}, out_dir / f"{task}.png")
    return summary


def arm_label(summary: dict) -> str:
    """An evaluation's name in its plot: sampler/distribution, and a latency that is not the
    paper's, so an ablation's plot never reads as the paper's arm."""
    label = f"{summary['sampler']}/{summary['distribution']}"
    if "latency_s" in summary:
        label += f" at {1000 * summary['latency_s']:g} ms"
    return label


def _previous_wall_s(out_dir: Path) -> float:
    """The wall time of the commands that wrote `out_dir`'s summary before (0 without one)."""
    path = out_dir / T.SUMMARY_FILE
    if not path.is_file():
        return 0.0
    wall = read_json_object(path, "evaluation summary").get("wall_s", 0.0)
    return float(wall) if isinstance(wall, (int, float)) and not isinstance(wall, bool) else 0.0


def default_out(task: str, policy: str, sampler: str | None, distribution: str, seed_base: int,
                mode: str = "auto", latency_s: float | None = None) -> str:
    """Where an evaluation's records go without --out: one directory per evaluation, so the
    same command run again resumes it (a shared-mode one, or one at another latency, apart)."""
    name = os.path.basename(os.path.normpath(policy))
    suffix = "" if mode == "auto" else f"-{mode}"
    if latency_s is not None:
        suffix += f"-latency{latency_s * 1e3:g}ms"
    return os.path.join("out", "eval", task, f"{name}-{(sampler or 'default').replace(':', '')}-"
                                             f"{distribution}-{seed_base}{suffix}")


def _policy_default_sampler(policy: str) -> str:
    return _policy(policy, None).sampler
