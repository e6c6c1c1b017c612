#!/usr/bin/env python3
"""The one command line of the project: parses arguments and calls into the packages.

Every subcommand returns a dict of figures; `--json` prints it as one JSON object on the
last stdout line. Bad input (common.errors.UserError, or arguments argparse refuses) prints
one `error:` line and exits with 2.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys

SEED_MAX = 2**32 - 1        # numpy's seeds (SeedSequence, default_rng) are in 0..2**32 - 1


# Argument types: each argument is checked where it is parsed, so bad input fails before any
# work starts; an ArgumentTypeError becomes `error: --name: message` (see _Parser).
def _integer(text: str, *, lo: int, hi: int | None = None, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r} (expected {what})") from None
    if value < lo or (hi is not None and value > hi):
        raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
    return value


def _positive_int(text: str) -> int:
    return _integer(text, lo=1, what="an integer ≥ 1")


def _index(text: str) -> int:
    return _integer(text, lo=0, what="an integer ≥ 0")


def _seed(text: str) -> int:
    return _integer(text, lo=0, hi=SEED_MAX, what=f"a seed in 0..{SEED_MAX}")


def _number(text: str, what: str, *, allow_zero: bool = False) -> float:
    """A finite number > 0 (≥ 0 with allow_zero); `what` says what was expected."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid float value: {text!r} (expected {what})") from None
    if not (math.isfinite(value) and (value > 0 or allow_zero and value == 0)):   # float() accepts nan and inf
        raise argparse.ArgumentTypeError(f"expected {what}, got {text}")
    return value


def _positive(text: str, what: str) -> float:
    return _number(text, what)


MAX_SECONDS = 86_400.0      # a day: no run, trial or pause of this project is longer


def _seconds(text: str) -> float:
    value = _positive(text, "a finite number of seconds > 0")
    if value > MAX_SECONDS:
        raise argparse.ArgumentTypeError(f"expected at most {MAX_SECONDS:.0f} s (a day), got {text}")
    return value


def _rate(text: str) -> float:
    return _positive(text, "a finite number > 0")


def _latency_s(text: str) -> float:
    """--latency-ms, in seconds: a finite number of milliseconds ≥ 0 (its upper bound, the
    policy's inference period, is checked where the policy is run)."""
    return _number(text, "a finite number of milliseconds ≥ 0", allow_zero=True) / 1e3


def _sampler(text: str) -> str:
    """A sampler spec of the method registry (policies/methods: flow:N, ddpm:N, ddim:N,
    supervised); whether it fits the checkpoint's method is checked when the checkpoint
    loads, before any work."""
    from policies.methods import check_sampler_syntax   # the registry (imports torch)

    try:
        check_sampler_syntax(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _checked(check, what: str):
    """An argparse type from a common.io check: its UserError becomes argparse's message."""
    def parse(text: str) -> str:
        from common.errors import UserError

        try:
            check(text, what)
        except UserError as e:
            raise argparse.ArgumentTypeError(str(e).removeprefix(f"{what} ")) from None
        return text
    parse.__name__ = what
    return parse


def _need_file(path: str, what: str) -> None:
    from common.errors import UserError

    if not os.path.isfile(path):
        raise UserError(f"{what} '{path}'" + (" is a directory: expected a file"
                                               if os.path.isdir(path) else ": no such file"))


def _need_dir(path: str, what: str) -> None:
    from common.errors import UserError

    if not os.path.isdir(path):
        raise UserError(f"{what} '{path}'" + (" is a file: expected a directory"
                                               if os.path.exists(path) else ": no such directory"))


def _lcm_url(text: str) -> str:
    """--lcm-url, checked as it is parsed (apps/hardware.check_lcm_url)."""
    from common.errors import UserError
    from apps.hardware import check_lcm_url

    try:
        return check_lcm_url(text)
    except UserError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix(f"--lcm-url {text!r}: ")) from None


def _existing_file(what):
    return _checked(_need_file, what)


def _existing_dir(what):
    return _checked(_need_dir, what)


def _need_policy(spec: str, what: str) -> None:
    """A checkpoint directory, or lerobot:<dir> (a LeRobot pretrained policy, docs/lerobot.md)."""
    _need_dir(spec.removeprefix("lerobot:"), what)


def _policy_dir(what):
    return _checked(_need_policy, what)


def _output_dir(what):
    from common.io import check_output_dir

    return _checked(check_output_dir, what)


def _output_file(what):
    from common.io import check_output_file

    return _checked(check_output_file, what)


def _cmd_sim(a):
    from apps.sim import run_sim
    from apps.simulator_tools import make_meshcat, serve_replay

    live = not a.no_meshcat
    meshcat = make_meshcat() if live or a.record_html else None
    figures = run_sim(task=a.task, mode=a.mode, duration=a.duration, seed=a.seed,
                      scenario_file=a.scenario, meshcat=meshcat, live=live, realtime=a.realtime,
                      record_html=a.record_html, policy=a.policy, sampler=a.sampler,
                      distribution=a.distribution, device=a.device, record=a.record,
                      record_camera=a.record_camera, latency_s=a.latency_s)
    if live and not a.exit and not a.record:   # a recording session has no replay to serve
        a.after_figures = lambda: serve_replay(meshcat)  # the page stays up with the replay
    return figures


def _cmd_hardware(a):
    from apps.hardware import run_driver, run_hardware
    from apps.simulator_tools import make_meshcat

    meshcat = make_meshcat() if a.meshcat or a.mode in ("teleop", "shared") else None
    camera = None if a.camera is None else a.camera == "on"
    if a.driver_only:
        return run_driver(task=a.task, lcm_url=a.lcm_url, duration=a.duration, seed=a.seed,
                          drop_state_after=a.drop_state_after, scenario_file=a.scenario, meshcat=meshcat,
                          camera=a.mode != "stand" if camera is None else camera)
    return run_hardware(task=a.task, mode=a.mode, lcm_url=a.lcm_url, sim_robot=a.sim_robot,
                        duration=a.duration, seed=a.seed, policy=a.policy, sampler=a.sampler,
                        drop_state_after=a.drop_state_after, scenario_file=a.scenario,
                        realtime=a.realtime, meshcat=meshcat, camera=camera)


def _cmd_eval(a):
    from apps.evaluate import evaluate

    return evaluate(task=a.task, policy=a.policy, sampler=a.sampler, trials=a.trials,
                    distribution=a.distribution, seed_base=a.seed_base, workers=a.workers,
                    ray=a.ray, out=a.out, max_duration=a.duration, tau_min=a.tau_min, mode=a.mode,
                    scenario=a.scenario, latency_s=a.latency_s)


def _cmd_experiment(a):
    from apps.experiment import experiment

    return experiment(study=a.study, out=a.out, workers=a.workers, ray=a.ray, epochs=a.epochs,
                      trials=a.trials, demonstrations=a.demonstrations, device=a.device,
                      tau_min=a.tau_min, ddpm_prediction=a.ddpm_prediction,
                      batch_size=a.batch_size, lr=a.lr, checkpoints=a.checkpoints)


def _cmd_bench(a):
    if a.what == "policy":
        from policies.bench import bench_policy

        return bench_policy(threads=a.threads)
    if a.what == "seiko":
        from apps.bench_seiko import bench_seiko

        return bench_seiko()
    if a.what == "camera":
        from apps.bench_camera import bench_camera

        return bench_camera(save_frame=a.save_frame, placements=a.placements)
    if a.what == "loop":
        from apps.bench_loop import bench_loop

        return bench_loop(task=a.task, duration=a.duration, seed=a.seed)
    if a.what == "hardware":
        from apps.bench_hardware import bench_hardware

        return bench_hardware(task=a.task, mode=a.mode, duration=a.duration, seed=a.seed, sim_robot=a.sim_robot,
                              camera=a.camera != "off")
    if a.what == "demonstrator":
        from apps.bench_demonstrator import bench_demonstrator

        return bench_demonstrator(task=a.task, seeds=a.seeds, seed=a.seed)
    if a.what == "fit":
        from common.errors import UserError
        from policies.fit import open_loop_fit

        if a.policy is None or a.dataset is None:
            raise UserError("bench fit: expected --policy CKPT and --dataset DIR (the demonstrations "
                            "to compare the policy's trajectories with)")
        return open_loop_fit(policy=a.policy, dataset=a.dataset, sampler=a.sampler, every_s=a.every)
    raise AssertionError(a.what)


def _cmd_collect(a):
    from apps.collect import collect

    return collect(task=a.task, episodes=a.episodes, out=a.out, seed=a.seed, workers=a.workers,
                   record_camera=a.record_camera, duration=a.duration, scenario_file=a.scenario)


def _cmd_replay(a):
    from apps.replay import replay

    return replay(dataset=a.dataset, episode=a.episode, record_html=a.record_html,
                  meshcat=not a.no_meshcat)


def _cmd_lerobot_view(a):
    from policies.lerobot_peer import write_view

    return write_view(a.dataset, a.out)


def _cmd_train(a):
    from diagrams.tasks import task_names
    from policies.train import train

    overrides = {"lr": a.lr} if a.lr is not None else None
    diffusion = {"prediction": a.ddpm_prediction} if a.ddpm_prediction else None
    episodes = None
    if a.successful_only:
        from apps.collect import successful_episodes

        episodes = successful_episodes(a.dataset)
    return train(dataset=a.dataset, method=a.method, out=a.out, epochs=a.epochs,
                 device=a.device, resume=a.resume, seed=a.seed, batch_size=a.batch_size,
                 train_config=overrides, diffusion_config=diffusion, episodes=episodes,
                 threads=a.threads, tasks=task_names())


class _Help(argparse.HelpFormatter):
    """Every option's help says its default, unless the text already does."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default is None or action.default is False
                or action.default == argparse.SUPPRESS or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """Bad arguments are bad input too: one `error:` line and exit code 2, no usage block."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message):
        # "argument --seed: expected …" reads as "--seed: expected …"
        message = " ".join(message.splitlines()).removeprefix("argument ")
        print(f"error: {message}", file=sys.stderr)
        sys.exit(2)


def _add_sim(sub, tasks):
    """`run.py sim`: one task simulated, optionally live in Meshcat."""
    s = sub.add_parser("sim", help="simulate one task's station (optionally live in Meshcat)")
    s.add_argument("--task", required=True, choices=tasks, metavar="TASK",
                   help=f"one of {', '.join(tasks)}")
    s.add_argument("--mode", default="stand", choices=("stand", "teleop", "auto", "shared"),
                   help="stand: hold the initial posture; teleop: drive the hands; "
                        "auto/shared: policy in the loop")
    s.add_argument("--duration", type=_seconds, default=None,
                   help="simulated seconds (default: the scenario's simulation_duration; with "
                        "--record: the whole session's, default until quit or Ctrl-C)")
    s.add_argument("--seed", type=_seed, default=0, help="seed of the randomised initial state")
    s.add_argument("--scenario", type=_existing_file("--scenario"), default=None,
                   help="scenario YAML (default: the task's)")
    s.add_argument("--distribution", default="in", choices=("in", "out"),
                   help="initial-state ranges: in-distribution or out-of-distribution")
    s.add_argument("--no-meshcat", action="store_true", help="run without the visualiser")
    s.add_argument("--exit", action="store_true",
                   help="exit when the run ends (default with Meshcat: the page stays up with "
                        "the run as a replay until Ctrl-C)")
    s.add_argument("--realtime", type=_rate, default=None,
                   help="target real-time rate (1.0 = wall clock); default: 1.0 with Meshcat, "
                        "else as fast as possible")
    s.add_argument("--record-html", type=_output_file("--record-html"), default=None,
                   metavar="FILE", help="write a self-contained Meshcat replay to FILE")
    s.add_argument("--policy", type=_policy_dir("--policy"), default=None, metavar="CKPT",
                   help="policy checkpoint, or lerobot:<dir> (auto/shared; default: the task's "
                        "shipped policy, models/policies/<task>_flow)")
    s.add_argument("--sampler", type=_sampler, default=None, help="flow:N, ddpm:N, ddim:N or supervised")
    s.add_argument("--latency-ms", dest="latency_s", type=_latency_s, default=None, metavar="MS",
                   help="auto, shared: each inference takes effect MS simulated ms after it starts "
                        "(default: the paper's inference time of the sampler, as eval's trials)")
    s.add_argument("--device", default=None, choices=("keyboard", "gamepad", "spacemouse"),
                   help="teleop/shared: the operator's device (default keyboard: the Meshcat "
                        "page's keys, one hand at a time; gamepad: both hands from a gamepad's "
                        "sticks through Meshcat; spacemouse: two SpaceMice, pip install -e "
                        "'.[spacemouse]')")
    s.add_argument("--record", type=_output_dir("--record"), default=None, metavar="DIR",
                   help="teleop/shared: append each episode the operator ends (G start, E end "
                        "and save, X discard, Q quit) to the dataset DIR, as collect writes it")
    s.add_argument("--record-camera", action="store_true", help="with --record: also store the "
                   "head camera's colour video, as collect --record-camera does (needs '.[video]')")
    s.set_defaults(func=_cmd_sim)
    return s


def _add_hardware(sub, tasks):
    """`run.py hardware`: the controller over LCM."""
    h = sub.add_parser("hardware", help="run the controller over LCM against the robot or the "
                                        "simulated driver (docs/hardware.md)")
    h.add_argument("--lcm-url", required=True, metavar="URL", type=_lcm_url,
                   help="memq:// (with --sim-robot, one process) or the robot's udpm://GROUP:PORT?ttl=N")
    h.add_argument("--task", required=True, choices=tasks, metavar="TASK", help=f"one of {', '.join(tasks)}")
    h.add_argument("--mode", default="stand", choices=("stand", "teleop", "auto", "shared"),
                   help="stand: hold the measured posture; teleop: drive the hands from Meshcat; "
                        "auto/shared: policy in the loop")
    h.add_argument("--policy", type=_existing_dir("--policy"), default=None, metavar="CKPT",
                   help="policy checkpoint (auto/shared; default: the task's shipped policy)")
    h.add_argument("--sampler", type=_sampler, default=None, help="flow:N, ddpm:N, ddim:N or supervised")
    h.add_argument("--sim-robot", action="store_true",
                   help="run the simulated robot driver beside the controller: in this process "
                        "on memq://, in a process of its own on udpm://")
    h.add_argument("--driver-only", action="store_true",
                   help="run only the simulated robot driver (a second process on udpm://)")
    h.add_argument("--duration", type=_seconds, default=10.0, help="seconds to run (default 10)")
    h.add_argument("--drop-state-after", type=_seconds, default=None, metavar="S",
                   help="the simulated driver stops publishing its state after S s (the watchdog's test)")
    h.add_argument("--seed", type=_seed, default=0, help="seed of the simulated driver's scene")
    h.add_argument("--scenario", type=_existing_file("--scenario"), default=None,
                   help="scenario YAML (default: the task's)")
    h.add_argument("--realtime", type=_rate, default=1.0,
                   help="--sim-robot on memq://: the real-time rate of the lockstep (default 1.0)")
    h.add_argument("--meshcat", action="store_true",
                   help="draw the simulated robot (and the operator's view) in Meshcat")
    h.add_argument("--camera", choices=("on", "off"), default=None,
                   help="whether the simulated driver publishes the head camera (default: off in "
                        "--mode stand, which reads no image, on otherwise)")
    h.set_defaults(func=_cmd_hardware)
    return h


def _add_bench(sub, tasks):
    """`run.py bench`: the speed and quality figures."""
    b = sub.add_parser("bench", help="measure speed and quality figures")
    b.add_argument("what", choices=("seiko", "camera", "policy", "loop", "demonstrator", "fit", "hardware"))
    b.add_argument("--task", choices=tasks, default="reach",
                   help="loop, demonstrator: the task whose demonstrator runs (default reach)")
    b.add_argument("--seeds", type=_positive_int, default=400,
                   help="demonstrator: episodes whose scene and plan are drawn (default 400)")
    b.add_argument("--duration", type=_seconds, default=20.0, help="loop, hardware: simulated seconds")
    b.add_argument("--mode", default="stand", choices=("stand", "teleop", "auto", "shared"),
                   help="hardware: the controller's mode (default stand)")
    b.add_argument("--sim-robot", action="store_true",
                   help="hardware: against the simulated driver in a second process, over udpm:// "
                        "inside a network namespace of its own (needs root; docs/hardware.md)")
    b.add_argument("--camera", choices=("on", "off"), default="on",
                   help="hardware: whether the simulated driver sends the head camera (default on: "
                        "the image bandwidth)")
    b.add_argument("--seed", type=_seed, default=1,
                   help="loop, demonstrator: the --seed of collect whose episodes are drawn (default 1)")
    b.add_argument("--save-frame", type=_output_file("--save-frame"), default=None,
                   metavar="PATH", help="camera: write a PNG")
    b.add_argument("--placements", type=_positive_int, default=60, help="camera: tag placements")
    b.add_argument("--threads", type=_positive_int, default=1, help="policy: torch threads")
    b.add_argument("--policy", type=_existing_dir("--policy"), default=None, metavar="CKPT",
                   help="fit: the checkpoint whose open-loop trajectories are compared")
    b.add_argument("--dataset", type=_existing_dir("--dataset"), default=None, metavar="DIR",
                   help="fit: the demonstrations they are compared with (training or held-out)")
    b.add_argument("--sampler", type=_sampler, default=None,
                   help="fit: flow:N, ddpm:N, ddim:N or supervised (default: the method's)")
    b.add_argument("--every", type=_seconds, default=0.5, metavar="S",
                   help="fit: seconds between two compared frames of an episode")
    b.set_defaults(func=_cmd_bench)
    return b


def _add_collect(sub, tasks):
    """`run.py collect`: the scripted demonstrations."""
    c = sub.add_parser("collect", help="record demonstrations by the scripted demonstrator")
    c.add_argument("--task", required=True, choices=tasks, metavar="TASK",
                   help=f"one of {', '.join(tasks)}")
    c.add_argument("--episodes", type=_positive_int, required=True,
                   help="episodes of this --seed the dataset should hold; a rerun records "
                        "only the missing ones")
    c.add_argument("--out", type=_output_dir("--out"), required=True,
                   help="dataset directory (appended to)")
    c.add_argument("--seed", type=_seed, default=0,
                   help="seed of the episodes' seeds (common/random_streams.episode_seed)")
    c.add_argument("--workers", type=_positive_int, default=1,
                   help="local worker processes recording episodes side by side")
    c.add_argument("--duration", type=_seconds, default=None,
                   help="cap each episode at this many simulated seconds (quick looks, tests)")
    c.add_argument("--record-camera", action="store_true", help="also store the head camera's "
                   "colour frames as the video observation.images.head (the `video` extra)")
    c.add_argument("--scenario", type=_existing_file("--scenario"), default=None, metavar="YAML",
                   help="a scenario file of the task instead of its own, e.g. "
                        "diagrams/scenarios/dishwasher_disturbance.yaml (each episode records "
                        "the scenario it ran)")
    c.set_defaults(func=_cmd_collect)
    return c


def _add_replay(sub):
    """`run.py replay`: a recorded episode again."""
    r = sub.add_parser("replay", help="watch a recorded episode again in Meshcat")
    r.add_argument("dataset", type=_existing_dir("dataset"))
    r.add_argument("--episode", type=_index, default=0, help="the episode's index in the dataset")
    r.add_argument("--record-html", type=_output_file("--record-html"), default=None,
                   help="write the replay as a self-contained Meshcat HTML file",
                   metavar="FILE")
    r.add_argument("--no-meshcat", action="store_true", help="replay without the visualiser (checks the episode)")
    r.set_defaults(func=_cmd_replay)
    return r


def _add_lerobot_view(sub):
    """`run.py lerobot-view`: a dataset as LeRobot's policies learn from it (docs/lerobot.md)."""
    v = sub.add_parser("lerobot-view", help="write the policy's view of a dataset for lerobot-train "
                                            "(needs lerobot: docs/lerobot.md)")
    v.add_argument("dataset", type=_existing_dir("dataset"))
    v.add_argument("--out", type=_output_dir("--out"), required=True,
                   help="a new directory: the view as a LeRobot v3 dataset at 5 Hz")
    v.set_defaults(func=_cmd_lerobot_view)
    return v


def _add_train(sub):
    """`run.py train`: a policy from a dataset."""
    from policies.methods import METHODS  # the method registry: names only, no torch import

    t = sub.add_parser("train", help="train a policy on a dataset")
    t.add_argument("--dataset", type=_existing_dir("--dataset"), required=True,
                   help="the demonstrations (a dataset written by collect or a teleop session)")
    t.add_argument("--method", required=True, choices=METHODS, help=f"one of {', '.join(METHODS)}")
    t.add_argument("--out", type=_output_dir("--out"), required=True, metavar="CKPT",
                   help="checkpoint directory")
    t.add_argument("--epochs", type=_positive_int, default=None,
                   help="passes over the data (default: the run config's 100; paper 5000)")
    t.add_argument("--batch-size", type=_positive_int, default=None, help="default 256 (the paper's)")
    t.add_argument("--lr", type=_rate, default=None,
                   help="peak learning rate (default 1e-4, the paper's)")
    t.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="where to train")
    t.add_argument("--threads", type=_positive_int, default=1,
                   help="torch CPU threads (default 1: faster than 2 on a small network, "
                        "docs/performance.md)")
    t.add_argument("--resume", action="store_true", help="continue from CKPT's last state")
    t.add_argument("--ddpm-prediction", default=None, choices=("sample", "epsilon"),
                   help="ddpm: the network predicts the clean trajectory (default) or the noise "
                        "(the paper's vanilla DDPM)")
    t.add_argument("--seed", type=_seed, default=0, help="seed of the weights and the batch order")
    t.add_argument("--successful-only", action="store_true",
                   help="train only on the episodes whose recorded outcome is a success without "
                        "a fall (the scripted demonstrator's failures stay in the dataset)")
    t.set_defaults(func=_cmd_train)
    return t


def _add_eval(sub, tasks):
    """`run.py eval`: a policy over seeded trials."""
    e = sub.add_parser("eval", help="evaluate a policy over seeded trials")
    e.add_argument("--task", required=True, choices=tasks, metavar="TASK",
                   help=f"one of {', '.join(tasks)}")
    e.add_argument("--policy", type=_policy_dir("--policy"), required=True, metavar="CKPT",
                   help="a checkpoint directory written by train, or lerobot:<dir>, a LeRobot "
                        "policy trained on the policy's view of a dataset (docs/lerobot.md)")
    e.add_argument("--sampler", type=_sampler, default=None,
                   help="flow:N, ddpm:N, ddim:N or supervised (default: the method's)")
    e.add_argument("--trials", type=_positive_int, required=True, help="trials, seeds B … B + N − 1")
    e.add_argument("--mode", default="auto", choices=("auto", "shared"),
                   help="auto: the policy alone; shared: the task's scripted demonstrator drives "
                        "the left hand, the policy the rest (docs/evaluation.md)")
    e.add_argument("--distribution", default="in", choices=("in", "out"),
                   help="the scenes' ranges: in or out of the training distribution")
    e.add_argument("--seed-base", type=_seed, default=0,
                   help="trial k uses seed SEED_BASE + k (its scene and the policy's noise)")
    e.add_argument("--workers", type=_positive_int, default=1, help="local worker processes")
    e.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the trials as Ray tasks on this cluster ('auto': the local one)")
    e.add_argument("--duration", type=_seconds, default=None,
                   help="cap each trial at this many simulated seconds (default: the task's horizon)")
    e.add_argument("--tau-min", type=_seconds, default=None,
                   help="contact hysteresis: s since the last switch before the next (default 2; "
                        "the paper's 20, docs/evaluation.md)")
    e.add_argument("--latency-ms", dest="latency_s", type=_latency_s, default=None, metavar="MS",
                   help="each inference takes effect MS simulated ms after it starts (default: the "
                        "paper's inference time of the sampler; docs/evaluation.md §Latency)")
    e.add_argument("--scenario", type=_existing_file("--scenario"), default=None, metavar="YAML",
                   help="a scenario file of the task instead of its own, e.g. "
                        "diagrams/scenarios/dishwasher_disturbance.yaml (a trial with "
                        "disturbances is decided once every pull has let go)")
    e.add_argument("--out", type=_output_dir("--out"), default=None,
                   help="directory of the trial records (a rerun skips the recorded trials); "
                        "default out/eval/<task>/<checkpoint>-<sampler>-<distribution>-<seed base>")
    e.set_defaults(func=_cmd_eval)
    return e


def _add_experiment(sub):
    """`run.py experiment`: the paper's studies."""
    from apps.budget import CURVES  # the budget curves (no heavy imports)
    from apps.studies import STUDIES  # the study registry (no heavy imports)

    x = sub.add_parser("experiment", help="the paper's study: collect, train, evaluate, report")
    x.add_argument("study", choices=tuple(STUDIES) + tuple(CURVES),
                   help="reach, tbox: the four methods compared; ubox: the tbox study's Flow "
                        "policy alone and with the scripted operator's left hand (shared); "
                        "tbox_budget, dishwasher_budget: Flow's success against its training "
                        "epochs on that study's demonstrations (in results/<study>/ beside --out)")
    x.add_argument("--out", type=_output_dir("--out"), required=True,
                   help="study directory (a rerun continues where it stopped)")
    x.add_argument("--workers", type=_positive_int, default=1,
                   help="local processes: collecting and evaluating run K at a time; with "
                        "K > 1 the methods train side by side, one single-thread process each")
    x.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the trials as Ray tasks on the cluster at ADDRESS ('auto': a running one)")
    x.add_argument("--epochs", type=_positive_int, default=None,
                   help="training epochs of every method (default: the study's CPU budget, "
                        "4 for reach, 12 for the T-box, as its budget curve chose "
                        "(results/tbox_budget/REPORT.md); the paper's 5000 need a GPU)")
    x.add_argument("--batch-size", type=_positive_int, default=None, help="default 64 (paper 256)")
    x.add_argument("--lr", type=_rate, default=None, help="peak learning rate (default 1e-3; paper 1e-4)")
    x.add_argument("--trials", type=_positive_int, default=None,
                   help="trials per method and distribution (default: the paper's 100; U-box 30 per arm)")
    x.add_argument("--checkpoints", type=_existing_dir("--checkpoints"), default=None, metavar="DIR",
                   help="ubox: the folder of the checkpoints it evaluates (<method>/ in it; "
                        "default: the tbox study's beside --out, e.g. results/tbox/checkpoints)")
    x.add_argument("--demonstrations", type=_positive_int, default=None,
                   help="demonstrations to collect (default: the paper's 86 reach, 68 T-box)")
    x.add_argument("--device", default="cpu", choices=("cpu", "cuda"), help="where to train")
    x.add_argument("--tau-min", type=_seconds, default=None, help="as eval --tau-min")
    x.add_argument("--ddpm-prediction", default=None, choices=("sample", "epsilon"),
                   help="as train --ddpm-prediction")
    x.set_defaults(func=_cmd_experiment)
    return x


def build_parser() -> argparse.ArgumentParser:
    from diagrams.tasks import task_names  # the task registry (diagrams/tasks/)

    tasks = task_names()
    p = _Parser(prog="run.py", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    # in this order in the usage line and the list of commands
    for sp in (_add_sim(sub, tasks), _add_hardware(sub, tasks), _add_bench(sub, tasks), _add_collect(sub, tasks),
               _add_replay(sub), _add_train(sub), _add_eval(sub, tasks), _add_experiment(sub),
               _add_lerobot_view(sub)):
        sp.add_argument("--json", action="store_true",
                        help="print the figures as one JSON object on the last line")
    return p


def main(argv=None) -> int:
    from common.errors import UserError

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:     # bad arguments (or --help): main returns the exit code
        return e.code
    # Progress and per-episode lines go to stderr; stdout stays the figures.
    logging.basicConfig(stream=sys.stderr, level=logging.WARNING, format="%(name)s: %(message)s")
    for name in ("collect", "eval"):
        logging.getLogger(name).setLevel(logging.INFO)
    try:
        figures = args.func(args) or {}
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(figures))
    else:
        for k, v in figures.items():
            print(f"{k}: {v}")
    after = getattr(args, "after_figures", None)  # e.g. the sim's Meshcat page staying up
    if after is not None:
        sys.stdout.flush()
        after()
    # trials that raised are no outcomes: the summary is written, and the exit code says so
    return 1 if args.command == "eval" and figures.get("errors") else 0


if __name__ == "__main__":
    sys.exit(main())
