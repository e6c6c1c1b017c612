"""Bad input never costs work (issue 16): every command gives one `error:` line and exit code
2 before it starts, leaves the dataset or checkpoint as it was, and collect resumes.

The datasets and checkpoints are tiny and written directly (policies.synthetic, a one-epoch
training of a small network); nothing here runs the simulator except two short checks.
The table of bad inputs runs each command through run.main in this process; the other tests
start `run.py` as a user does.
"""
import contextlib
import hashlib
import io
import json
import os
import shutil
import pathlib
import resource
import subprocess
import sys
import time
import types

import numpy as np
import pytest

import run as run_py
from apps.collect import episode_seed, missing_episodes
from common.errors import UserError
from policies.dataset import DatasetReader, DatasetWriter
from policies.synthetic import reach_episode

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = {"down_dims": (8, 16, 16), "time_embed_dim": 16, "n_groups": 4}
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning",
                                        "ignore::torch.jit.TracerWarning")


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(*args, timeout=120):
    """`run.py args` in a subprocess; `.seconds` its wall time, `.cpu_seconds` its CPU time
    (what "before any work" is checked on: it does not grow with the machine's other load)."""
    t0, c0 = time.perf_counter(), _children_cpu_s()
    p = subprocess.run([sys.executable, "run.py", *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    p.seconds, p.cpu_seconds = time.perf_counter() - t0, _children_cpu_s() - c0
    return p


def run_in_process(*args):
    """`run.py args` through run.main in this process (the same code as a subprocess but for
    the interpreter's start, ~2 s each here): its exit code and what it printed."""
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run_py.main([str(a) for a in args])
    return types.SimpleNamespace(returncode=code, stdout=out.getvalue(), stderr=err.getvalue(),
                                 seconds=time.perf_counter() - t0)


def error_line(p) -> str:
    """The one `error:` line of a refused command (exit 2, no traceback)."""
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    lines = [l for l in p.stderr.splitlines() if l.startswith("error:")]
    assert len(lines) == 1, p.stderr
    return lines[0]


def digest(root) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def dataset_src(tmp_path_factory):
    """Two synthetic reach episodes, with the plant positions replay reads (the robot's 29)."""
    root = tmp_path_factory.mktemp("src") / "reach"
    rng = np.random.default_rng(0)
    w = DatasetWriter(root, task_name="reach", tag_ids=[0],
                      extra_features={"sim.plant_q": ((29,), None, "float64")})
    for i, mode in enumerate((1, -1)):
        ep = reach_episode(rng, mode=mode, wait_s=0.3, move_s=0.5, hold_s=0.2)
        ep["sim.plant_q"] = np.zeros((len(ep["right_hand.tau"]), 29))
        w.add_episode(ep, scenario_yaml=f"random_seed: {i}\n", seed=i)
    return root


@pytest.fixture(scope="module")
def ckpt_src(dataset_src, tmp_path_factory, one_thread):
    from policies.train import train

    out = tmp_path_factory.mktemp("src") / "flow"
    train(str(dataset_src), "flow", str(out), epochs=1, model_config=SMALL, progress=False)
    return out


@pytest.fixture
def readonly_dir(tmp_path):
    """A directory nobody can write in, root included (immutable), or skip."""
    d = tmp_path / "readonly"
    d.mkdir()
    d.chmod(0o555)
    probe = d / "probe"
    try:
        probe.touch()
    except OSError:
        pass
    else:                                   # root ignores the mode bits
        probe.unlink()
        if subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode != 0:
            pytest.skip("cannot make a read-only directory here")
    yield d
    subprocess.run(["chattr", "-i", str(d)], capture_output=True)
    d.chmod(0o755)


# -- corruptions of a copy of the dataset or checkpoint ------------------------------------
def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _edit_config(**changes):
    def edit(ckpt):
        cfg = json.loads((ckpt / "config.json").read_text())
        for key, value in changes.items():
            *parents, leaf = key.split(".")
            d = cfg
            for k in parents:
                d = d[k]
            d[leaf] = value
        (ckpt / "config.json").write_text(json.dumps(cfg))
    return edit


DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"
INFO = "meta/info.json"
REACH_YAML = pathlib.Path(__file__).resolve().parents[1] / "diagrams" / "scenarios" / "reach.yaml"


def _edit_info(**changes):
    def edit(ds):
        info = json.loads((ds / INFO).read_text())
        info.update(changes)
        (ds / INFO).write_text(json.dumps(info))
    return edit


def _scenario(old, new):
    """A copy of the reach scenario with one text replaced (the case's directory's S.yaml)."""
    def write(d):
        text = REACH_YAML.read_text()
        assert old in text, old
        d.mkdir(exist_ok=True)
        (d / "S.yaml").write_text(text.replace(old, new, 1))
    return write


def _eval_dir(name, content):
    """An evaluation directory E whose file `name` holds `content`."""
    def write(d):
        d.mkdir(exist_ok=True)
        (d / name).write_text(content)
    return write


def _negative_mass_scene(d):
    """A T-box scene whose box has a negative mass, and the T-box scenario that loads it."""
    tbox = REACH_YAML.parent / "tbox.yaml"
    sdf = (REACH_YAML.parents[2] / "models" / "scenes" / "tbox.sdf").read_text()
    d.mkdir(exist_ok=True)
    (d / "tbox.sdf").write_text(sdf.replace("<mass>1.5</mass>", "<mass>-1.5</mass>", 1))
    (d / "S.yaml").write_text(tbox.read_text().replace(
        "package://multisupport_models/scenes/tbox.sdf", f"file://{d / 'tbox.sdf'}", 1))


SIM_S = ["sim", "--task", "reach", "--scenario", "S/S.yaml", "--no-meshcat"]
COLLECT_S = ["collect", "--task", "reach", "--episodes", "1", "--out", "T", "--scenario", "S/S.yaml"]
EVAL_C = ["eval", "--task", "reach", "--policy", "C", "--trials", "1", "--out", "T"]

# (id, what the case starts from, how it is broken, command, words of the error line).
# In commands, D is the dataset, C the checkpoint, T a fresh directory. Every case must end
# in exit code 2 with one error line that names the input, and leave D or C unchanged.
ROOT_DIR = pathlib.Path(__file__).resolve().parents[1]
CASES = [
    ("sim-duration-nan", None, None, ["sim", "--task", "reach", "--duration", "nan"],
     ["--duration", "expected a finite number of seconds > 0", "nan"]),
    ("sim-duration-inf", None, None, ["sim", "--task", "reach", "--duration", "inf"],
     ["--duration", "inf"]),
    ("sim-duration-negative", None, None, ["sim", "--task", "reach", "--duration", "-1"],
     ["--duration", "-1"]),
    ("sim-seed-negative", None, None, ["sim", "--task", "reach", "--seed", "-1"],
     ["--seed", "0..4294967295", "-1"]),
    ("collect-seed-negative", "dataset", None,
     ["collect", "--task", "reach", "--episodes", "1", "--out", "D", "--seed", "-1"],
     ["--seed", "-1"]),
    ("train-seed-negative", "dataset", None,
     ["train", "--dataset", "D", "--method", "flow", "--out", "T", "--seed", "-1"],
     ["--seed", "-1"]),
    ("train-threads-zero", "dataset", None,
     ["train", "--dataset", "D", "--method", "flow", "--out", "T", "--threads", "0"],
     ["--threads", "0"]),
    ("train-seed-too-large", "dataset", None,
     ["train", "--dataset", "D", "--method", "flow", "--out", "T", "--seed", str(2**32)],
     ["--seed", str(2**32)]),
    ("train-info-not-an-object", "dataset", lambda d: (d / INFO).write_text("[1, 2]\n"),
     ["train", "--dataset", "D", "--method", "flow", "--out", "T"],
     [INFO, "expected a JSON object, got a list"]),
    ("replay-info-not-an-object", "dataset", lambda d: (d / INFO).write_text('"reach"\n'),
     ["replay", "D", "--no-meshcat"], [INFO, "expected a JSON object, got a string"]),
    ("train-truncated-data", "dataset", lambda d: _truncate(d / DATA),
     ["train", "--dataset", "D", "--method", "flow", "--out", "T"],
     [DATA, "sha256"]),
    ("replay-truncated-data", "dataset", lambda d: _truncate(d / DATA),
     ["replay", "D", "--no-meshcat"], [DATA, "not a readable parquet file"]),
    ("train-truncated-episodes", "dataset", lambda d: _truncate(d / EPISODES),
     ["train", "--dataset", "D", "--method", "flow", "--out", "T"],
     [EPISODES, "not a readable parquet file"]),
    ("replay-truncated-episodes", "dataset", lambda d: _truncate(d / EPISODES),
     ["replay", "D", "--no-meshcat"], [EPISODES, "not a readable parquet file"]),
    ("collect-truncated-info", "dataset", lambda d: _truncate(d / INFO),
     ["collect", "--task", "reach", "--episodes", "1", "--out", "D"],
     [INFO, "not valid JSON"]),
    ("collect-truncated-episodes", "dataset", lambda d: _truncate(d / EPISODES),
     ["collect", "--task", "reach", "--episodes", "1", "--out", "D"],
     [EPISODES, "not a readable parquet file"]),
    ("collect-out-is-a-file", "dataset", None,
     ["collect", "--task", "reach", "--episodes", "1", "--out", "D/meta/info.json"],
     ["--out", INFO, "existing file"]),
    ("train-out-is-a-file", "dataset", None,
     ["train", "--dataset", "D", "--method", "flow", "--out", "D/meta/info.json"],
     ["--out", INFO, "existing file"]),
    ("ckpt-config-a-list", "ckpt", lambda c: (c / "config.json").write_text("[]\n"),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["config.json", "expected a JSON object, got a list"]),
    ("resume-config-a-list", "ckpt", lambda c: (c / "config.json").write_text("[]\n"),
     ["train", "--dataset", "DS", "--method", "flow", "--out", "C", "--resume"],
     ["config.json", "expected a JSON object, got a list"]),
    ("ckpt-config-truncated", "ckpt", lambda c: _truncate(c / "config.json"),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["config.json", "not valid JSON"]),
    ("ckpt-n-groups", "ckpt", _edit_config(**{"model.n_groups": 5}),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["config.json", "n_groups 5 does not divide the channels"]),
    ("ckpt-tags-vs-state-dim", "ckpt", _edit_config(tag_ids=[0, 1]),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["config.json", "tag_ids [0, 1] give a state of 40 numbers", "state_dim is 30"]),
    ("ckpt-other-method", "ckpt", _edit_config(method="ddpm"),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["config.json", "do not match", "method 'ddpm', trained with 'flow'"]),
    ("ckpt-edited-horizon", "ckpt", _edit_config(**{"model.horizon": 16}),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["config.json", "model.horizon 16, trained with 32"]),
    ("ckpt-edited-stride", "ckpt", _edit_config(stride=10),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["config.json", "stride 10, trained with 20"]),
    ("ckpt-edited-fps", "ckpt", _edit_config(fps=50),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["config.json", "fps 50, trained with 100"]),
    ("resume-edited-method", "ckpt", _edit_config(method="ddpm"),
     ["train", "--dataset", "DS", "--method", "ddpm", "--out", "C", "--resume"],
     ["config.json", "do not match", "method 'ddpm'"]),
    ("ckpt-truncated-weights", "ckpt", lambda c: _truncate(c / "model.safetensors"),
     ["sim", "--task", "reach", "--mode", "auto", "--policy", "C", "--no-meshcat"],
     ["model.safetensors", "safetensors"]),
    ("stand-with-policy", "ckpt", None,
     ["sim", "--task", "reach", "--policy", "C", "--no-meshcat"],
     ["--policy", "--mode stand"]),
    ("stand-with-sampler", None, None,
     ["sim", "--task", "reach", "--mode", "stand", "--sampler", "flow:5", "--no-meshcat"],
     ["--sampler", "--mode stand"]),
    ("bench-loop-duration-nan", None, None, ["bench", "loop", "--duration", "nan"],
     ["--duration", "nan"]),
    ("bench-loop-unknown-task", None, None, ["bench", "loop", "--task", "kitchen"],
     ["--task", "kitchen"]),
    ("bench-demonstrator-unknown-task", None, None, ["bench", "demonstrator", "--task", "kitchen"],
     ["--task", "kitchen"]),
    ("bench-demonstrator-zero-seeds", None, None, ["bench", "demonstrator", "--seeds", "0"],
     ["--seeds", "0"]),
    ("bad-sampler-syntax", None, None,
     ["sim", "--task", "reach", "--mode", "auto", "--sampler", "flow:x", "--no-meshcat"],
     ["--sampler", "flow:N", "'flow:x'"]),
    ("sim-scenario-of-another-task", None, None,
     ["sim", "--task", "reach", "--scenario", str(ROOT_DIR / "diagrams" / "scenarios" / "dishwasher.yaml"),
      "--no-meshcat"],
     ["--scenario", "is a 'dishwasher' scenario", "task 'reach'"]),
    ("collect-scenario-of-another-task", None, None,
     ["collect", "--task", "reach", "--episodes", "1", "--out", "D",
      "--scenario", str(ROOT_DIR / "diagrams" / "scenarios" / "dishwasher.yaml")],
     ["--scenario", "is a 'dishwasher' scenario", "task 'reach'"]),
    ("eval-trials-zero", "ckpt", None,
     ["eval", "--task", "reach", "--policy", "C", "--trials", "0", "--out", "T"],
     ["--trials", "0"]),
    ("eval-missing-policy", None, None,
     ["eval", "--task", "reach", "--policy", "C", "--trials", "2", "--out", "T"],
     ["--policy", "no such directory"]),
    ("eval-unknown-task", "ckpt", None,
     ["eval", "--task", "kitchen", "--policy", "C", "--trials", "2", "--out", "T"],
     ["--task", "kitchen"]),
    ("eval-seed-base-negative", "ckpt", None,
     ["eval", "--task", "reach", "--policy", "C", "--trials", "2", "--seed-base", "-1", "--out", "T"],
     ["--seed-base", "-1"]),
    # -- eval checks its policy before the first trial (issue 37)
    ("eval-sampler-of-another-method", "ckpt", None, EVAL_C + ["--sampler", "ddpm:10"],
     ["sampler 'ddpm:10'", "flow checkpoint"]),
    ("eval-checkpoint-of-another-task", "ckpt", None,
     ["eval", "--task", "tbox", "--policy", "C", "--trials", "1", "--out", "T"], ["--task tbox", "tags"]),
    ("eval-ddpm-weights-in-a-flow-directory", "ckpt", _edit_config(method="ddpm"), EVAL_C,
     ["config.json", "do not match"]),
    ("eval-config-truncated", "ckpt", lambda c: _truncate(c / "config.json"), EVAL_C,
     ["config.json", "not valid JSON"]),
    ("eval-out-is-a-checkpoint", "ckpt", None,
     ["eval", "--task", "reach", "--policy", "C", "--trials", "1", "--out", "C"],
     ["--out", "holds a checkpoint"]),
    ("eval-json-a-list", "evaldir", _eval_dir("eval.json", "[]\n"),
     ["eval", "--task", "reach", "--policy", "CK", "--trials", "1", "--out", "E"],
     ["eval.json", "expected a JSON object, got a list"]),
    ("eval-json-truncated", "evaldir", _eval_dir("eval.json", '{"task": "rea'),
     ["eval", "--task", "reach", "--policy", "CK", "--trials", "1", "--out", "E"],
     ["eval.json", "not valid JSON"]),
    ("eval-trial-seed-not-a-number", "evaldir",
     _eval_dir("trials.jsonl", '{"seed": "x", "success": true}\n{"seed": 1}\n'),
     ["eval", "--task", "reach", "--policy", "CK", "--trials", "1", "--out", "E"],
     ["trials.jsonl", "line 1", "'seed' is 'x'"]),
    ("experiment-stages-a-list", "evaldir", _eval_dir("stages.json", "[]\n"),
     ["experiment", "reach", "--out", "E"], ["stages.json", "expected a JSON object"]),
    ("experiment-stages-corrupt-entry", "evaldir", _eval_dir("stages.json", '{"collect": 3}\n'),
     ["experiment", "reach", "--out", "E"], ["stages.json", "stage 'collect'"]),
    # -- collect and train check the files, not only the metadata
    ("collect-data-file-deleted", "dataset", lambda d: (d / DATA).unlink(),
     ["collect", "--task", "reach", "--episodes", "2", "--out", "D"], ["episode 0", "missing"]),
    ("collect-data-file-truncated", "dataset", lambda d: _truncate(d / DATA),
     ["collect", "--task", "reach", "--episodes", "2", "--out", "D"], ["episode 0", "sha256"]),
    ("train-data-file-deleted", "dataset", lambda d: (d / DATA).unlink(),
     ["train", "--dataset", "D", "--method", "flow", "--out", "T"], ["episode 0", "missing"]),
    ("collect-total-episodes-negative", "dataset", _edit_info(total_episodes=-1),
     ["collect", "--task", "reach", "--episodes", "2", "--out", "D"], ["total_episodes", "-1"]),
    ("train-feature-not-an-object", "dataset", _edit_info(features={"timestamp": 1}),
     ["train", "--dataset", "D", "--method", "flow", "--out", "T"], ["feature 'timestamp'"]),
    ("train-tag-ids-not-numbers", "dataset", _edit_info(tag_ids=["a"]),
     ["train", "--dataset", "D", "--method", "flow", "--out", "T"], ["tag_ids", "'a'"]),
    ("train-bad-data-path", "dataset", _edit_info(data_path="../../{chunk_index}.parquet"),
     ["train", "--dataset", "D", "--method", "flow", "--out", "T"], ["data_path"]),
    ("train-unknown-task-name", "dataset", _edit_info(task_name="mars"),
     ["train", "--dataset", "D", "--method", "flow", "--out", "T"], ["task_name 'mars'", "reach"]),
    # -- train's outputs and its configuration
    ("train-out-empty", "dataset", None, ["train", "--dataset", "D", "--method", "flow", "--out", ""],
     ["--out", "is empty"]),
    ("train-out-is-the-dataset", "dataset", None,
     ["train", "--dataset", "D", "--method", "flow", "--out", "D"], ["--out", "holds a dataset"]),
    ("train-lr-huge", "dataset", None,
     ["train", "--dataset", "D", "--method", "flow", "--out", "T", "--lr", "1e30"], ["train.lr", "1e+30"]),
    ("resume-batch-size-zero", "ckpt", _edit_config(**{"train.batch_size": 0}),
     ["train", "--dataset", "DS", "--method", "flow", "--out", "C", "--resume"], ["train.batch_size 0"]),
    ("resume-lr-a-word", "ckpt", _edit_config(**{"train.lr": "fast"}),
     ["train", "--dataset", "DS", "--method", "flow", "--out", "C", "--resume"], ["train.lr 'fast'"]),
    ("resume-checkpoint-every-zero", "ckpt", _edit_config(**{"train.checkpoint_every_epochs": 0}),
     ["train", "--dataset", "DS", "--method", "flow", "--out", "C", "--resume"],
     ["train.checkpoint_every_epochs 0"]),
    # -- scenarios are validated whole, before anything is built
    ("scenario-weld-pose-nan", "scenario",
     _scenario("translation: [0.50, -0.12, 0.85]", "translation: [.nan, -0.12, 0.85]"), SIM_S,
     ["directives[", "X_PC holds NaN or inf"]),
    ("scenario-weld-rotation-inf", "scenario",
     _scenario("translation: [0.50, -0.12, 0.85]",
               "translation: [0.50, -0.12, 0.85]\n      rotation: !Rpy { deg: [0, 0, .inf] }"), SIM_S,
     ["X_PC holds NaN or inf"]),
    ("scenario-randomization-nan", "scenario", _scenario("min: [-0.05, -0.05, 0.0]", "min: [.nan, -0.05, 0.0]"), SIM_S,
     ["randomization of 'reach_platforms'", "NaN or inf"]),
    ("scenario-range-min-above-max", "scenario", _scenario("min: [-0.05, -0.05, 0.0]", "min: [0.5, -0.05, 0.0]"), SIM_S,
     ["randomization of 'reach_platforms'", "exceeds max"]),
    ("scenario-posture-nan", "scenario",
     _scenario("simulation_duration: 20.0", "simulation_duration: 20.0\nrobot:\n  initial_posture: {leg_left_4_joint: .nan}"), SIM_S,
     ["robot.initial_posture", "NaN or inf"]),
    ("scenario-base-two-values", "scenario",
     _scenario("simulation_duration: 20.0", "simulation_duration: 20.0\nrobot:\n  base_xy_yaw: [0.0, 0.0]"), SIM_S,
     ["robot.base_xy_yaw needs 3 values"]),
    ("scenario-negative-time-step", "scenario", _scenario("simulation_duration: 20.0", "simulation_duration: 20.0\nplant_config:\n  time_step: -0.01"), SIM_S,
     ["plant_config.time_step", "-0.01"]),
    ("scenario-tag-size-inf", "scenario", _scenario("size: 0.10", "size: .inf"), SIM_S,
     ["tags[0].size", "inf"]),
    ("scenario-seiko-weight-nan", "scenario", _scenario("w_hand_pos: 10.0", "w_hand_pos: .nan"), COLLECT_S,
     ["seiko.w_hand_pos", "nan"]),
    ("scenario-unknown-effector", "scenario", _scenario("- effector: right_hand", "- effector: tail"), SIM_S,
     ["effector_start", "'tail'"]),
    ("scenario-duration-a-billion", "scenario",
     _scenario("simulation_duration: 20.0", "simulation_duration: 1.0e9"), SIM_S,
     ["simulation_duration", "a day"]),
    ("scenario-detection-rate-zero", "scenario",
     _scenario("simulation_duration: 20.0", "simulation_duration: 20.0\ntag_detection_rate: 0.0"), SIM_S,
     ["tag_detection_rate", "> 0"]),
    ("scenario-detection-rate-above-fps", "scenario",
     _scenario("simulation_duration: 20.0", "simulation_duration: 20.0\ntag_detection_rate: 60.0"), SIM_S,
     ["tag_detection_rate 60.0", "fps (30.0 Hz)"]),
    ("scenario-negative-mass", "scenario", _negative_mass_scene,
     ["sim", "--task", "tbox", "--scenario", "S/S.yaml", "--no-meshcat"], ["tbox", "invalid inertia"]),
    ("sim-duration-a-billion", None, None, ["sim", "--task", "reach", "--duration", "1e9", "--no-meshcat"],
     ["--duration", "a day"]),
    ("experiment-unknown-study", None, None, ["experiment", "kitchen", "--out", "T"],
     ["study", "kitchen"]),
    # the U-box study evaluates the T-box study's checkpoints: none beside --out T
    ("experiment-ubox-without-tbox-checkpoints", None, None, ["experiment", "ubox", "--out", "T"],
     ["experiment ubox", "tbox study", "flow/model.safetensors", "--checkpoints"]),
    ("experiment-ubox-checkpoints-missing", None, None,
     ["experiment", "ubox", "--out", "T", "--checkpoints", "C"], ["--checkpoints", "no such directory"]),
]


# Measured > 3 s each: the command imports torch and reads the checkpoint or the dataset.
SLOW_CASES = {"train-info-not-an-object", "train-truncated-data", "train-truncated-episodes",
              "ckpt-config-a-list", "resume-config-a-list", "ckpt-config-truncated", "ckpt-n-groups",
              "ckpt-tags-vs-state-dim", "ckpt-other-method", "ckpt-edited-horizon",
              "ckpt-edited-stride", "ckpt-edited-fps", "resume-edited-method",
              "ckpt-truncated-weights", "eval-sampler-of-another-method", "eval-checkpoint-of-another-task",
              "eval-ddpm-weights-in-a-flow-directory", "eval-config-truncated", "eval-out-is-a-checkpoint",
              "eval-json-a-list", "eval-json-truncated", "eval-trial-seed-not-a-number",
              "train-data-file-deleted", "train-feature-not-an-object", "train-tag-ids-not-numbers",
              "train-bad-data-path", "train-unknown-task-name", "train-out-empty", "train-out-is-the-dataset",
              "train-lr-huge", "resume-batch-size-zero", "resume-lr-a-word", "resume-checkpoint-every-zero"}
# CPU seconds a refused command may take: importing torch and reading a checkpoint, not an
# episode, a trial or a training step (each costs more than this)
REFUSAL_CPU_S = 8.0


@pytest.mark.parametrize("start, break_it, args, words",
                         [pytest.param(*c[1:], id=c[0], marks=[pytest.mark.slow] * (c[0] in SLOW_CASES))
                          for c in CASES])
def test_bad_input_is_one_error_line_and_changes_nothing(
        start, break_it, args, words, dataset_src, ckpt_src, tmp_path):
    target = None
    if start == "dataset":
        target = tmp_path / "D"
        shutil.copytree(dataset_src, target)
    elif start == "ckpt":
        target = tmp_path / "C"
        shutil.copytree(ckpt_src, target)
    elif start == "evaldir":
        target = tmp_path / "E"
    elif start == "scenario":
        target = tmp_path / "S"
    if break_it:
        break_it(target)
    before = digest(target) if target else None
    names = {"D": tmp_path / "D", "C": tmp_path / "C", "T": tmp_path / "T", "DS": dataset_src,
             "E": tmp_path / "E", "CK": ckpt_src}
    argv = [f"{tmp_path / a[0]}/{a[2:]}" if a[:2] in ("D/", "S/") else names.get(a, a) for a in args]
    cpu0 = time.process_time()
    line = error_line(run_in_process(*argv))
    assert time.process_time() - cpu0 < REFUSAL_CPU_S, "the command worked before it refused"
    for w in words:
        assert w in line, line
    if target:
        assert digest(target) == before, "the command changed its input"
    assert not (tmp_path / "T").exists()


def test_auto_mode_without_a_shipped_policy_names_policy(monkeypatch, tmp_path):
    """Every task ships a policy now: an empty models folder stands for a checkout without."""
    import apps.modes

    monkeypatch.setattr(apps.modes, "SHIPPED_POLICIES", str(tmp_path))
    for task, owner in (("tbox", "tbox"), ("ubox", "tbox")):
        line = error_line(run_in_process("sim", "--task", task, "--mode", "auto", "--no-meshcat"))
        assert "--policy" in line and f"no policy is shipped for task '{task}'" in line, line
        assert f"{owner}_flow" in line, line


@pytest.mark.parametrize("command", ["collect", "train"])
def test_out_on_a_read_only_location_fails_before_any_work(command, readonly_dir, dataset_src):
    out = readonly_dir / "out"
    args = (["collect", "--task", "reach", "--episodes", "1", "--out", out] if command == "collect"
            else ["train", "--dataset", dataset_src, "--method", "flow", "--out", out])
    p = run(*args)
    line = error_line(p)
    assert "--out" in line and str(out) in line and "cannot write" in line, line
    assert p.cpu_seconds < 5, (p.cpu_seconds, p.seconds)  # an episode or a training step costs more
    assert not out.exists()


def test_out_on_an_existing_file_fails_within_5_cpu_s(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("keep me\n")
    p = run("collect", "--task", "reach", "--episodes", "3", "--out", f)
    assert "existing file" in error_line(p) and p.cpu_seconds < 5, (p.stderr, p.cpu_seconds, p.seconds)
    assert f.read_text() == "keep me\n"


def test_randomization_of_a_model_not_in_the_scene_is_refused(tmp_path):
    text = open(os.path.join(ROOT, "diagrams/scenarios/reach.yaml")).read()
    assert "- model: reach_platforms" in text
    f = tmp_path / "typo.yaml"
    f.write_text(text.replace("- model: reach_platforms", "- model: reach_platform"))
    line = error_line(run("sim", "--task", "reach", "--scenario", f, "--no-meshcat"))
    assert str(f) in line and "randomization" in line and "'reach_platform'" in line, line


@pytest.mark.slow
def test_the_scenario_duration_is_the_default(tmp_path):
    text = open(os.path.join(ROOT, "diagrams/scenarios/reach.yaml")).read()
    f = tmp_path / "short.yaml"
    f.write_text(text.replace("simulation_duration: 20.0", "simulation_duration: 0.2"))
    p = run("sim", "--task", "reach", "--scenario", f, "--no-meshcat", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.splitlines()[-1])["sim_time_s"] == pytest.approx(0.2)


@pytest.mark.slow
def test_replay_without_meshcat_starts_no_server(tmp_path):
    from pydrake.common.yaml import yaml_dump_typed
    from pydrake.multibody.plant import AddMultibodyPlant
    from pydrake.systems.framework import DiagramBuilder

    from diagrams.scenario import load_scenario
    from diagrams.station import ApplyRobot, ApplySceneDirectives, MakeParser, SampleScene

    scenario = load_scenario(task="reach")
    plant, _ = AddMultibodyPlant(scenario.plant_config, DiagramBuilder())
    parser = MakeParser(plant)
    ApplyRobot(scenario, plant, parser)
    ApplySceneDirectives(scenario, plant, parser, SampleScene(scenario, 3))
    plant.Finalize()
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    ep = reach_episode(np.random.default_rng(0), mode=1, wait_s=0.1, move_s=0.1, hold_s=0.1)
    ep["sim.plant_q"] = np.tile(q0, (len(ep["right_hand.tau"]), 1))
    DatasetWriter(tmp_path / "ds", task_name="reach", tag_ids=[0],
                  extra_features={"sim.plant_q": ((len(q0),), None, "float64")}).add_episode(
        ep, scenario_yaml=yaml_dump_typed(scenario), seed=3)
    p = run("replay", tmp_path / "ds", "--no-meshcat", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.splitlines()[-1])["frames"] == len(ep["right_hand.tau"])
    assert "Meshcat" not in p.stderr, p.stderr      # neither our URL line nor Drake's server


def test_a_consistent_checkpoint_loads_and_states_the_real_tag_mismatch(ckpt_src):
    from policies.inference import Policy

    p = Policy.load(ckpt_src, seed=0, jit=False)
    with pytest.raises(UserError) as e:
        p.check_compatible([0, 1])
    msg = str(e.value)
    assert "1 tag(s) [0] (a state of 30 numbers)" in msg and "[0, 1] (a state of 40)" in msg, msg


# -- collect resumes ------------------------------------------------------------------------
def test_missing_episodes_are_those_whose_seed_is_not_recorded():
    s = [episode_seed(5, e) for e in range(4)]
    assert len(set(s)) == 4
    assert missing_episodes(5, 3, []) == [0, 1, 2]
    assert missing_episodes(5, 3, [s[0]]) == [1, 2]          # killed during episode 2
    assert missing_episodes(5, 3, s[:3]) == []               # done: a rerun records nothing
    assert missing_episodes(5, 4, s[:3]) == [3]              # asking for more adds the rest
    assert missing_episodes(6, 2, s) == [0, 1]               # another seed adds its own


# run.py with the simulation replaced by synthetic episodes (same columns), so that a real
# SIGKILL in the middle of an episode costs a second rather than minutes
FAKE_COLLECT = r"""
import os, signal, sys
import numpy as np
import apps.collect as collect
import run
from policies.synthetic import reach_episode

kill_in = int(sys.argv[1])      # index within this run of the episode killed midway, -1: none
started = []

def fake_episode(task, seed, distribution="in", scenario_file=None):
    started.append(seed)
    if len(started) - 1 == kill_in:
        os.kill(os.getpid(), signal.SIGKILL)
    frames = reach_episode(np.random.default_rng(seed), mode=1 if seed % 2 else -1,
                           wait_s=0.1, move_s=0.2, hold_s=0.1)
    frames["timestamp"] = (np.arange(len(frames["right_hand.tau"])) / 100).astype(np.float32)
    return {"frames": frames, "scenario_yaml": f"random_seed: {seed}\n", "seed": seed,
            "figures": {"fell": False, "success": True, "platform": 0, "placement_error_m": 0.01}}

collect.run_episode = fake_episode
sys.exit(run.main(sys.argv[2:]))
"""


def fake_collect(kill_in, *args):
    return subprocess.run([sys.executable, "-c", FAKE_COLLECT, str(kill_in), "collect",
                           "--task", "reach", *map(str, args), "--json"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_collect_killed_during_episode_2_then_rerun_records_each_seed_once(tmp_path):
    D = tmp_path / "D"
    cmd = ["--episodes", 3, "--out", D, "--seed", 5]
    first = fake_collect(1, *cmd)
    assert first.returncode == -9, first.stderr                      # SIGKILL
    assert "dataset episode 0 (seed" in first.stderr
    assert DatasetReader(D).num_episodes == 1
    again = fake_collect(-1, *cmd)                                   # the same command
    assert again.returncode == 0, again.stderr
    assert "already holds 1 of the 3 episodes of --seed 5" in again.stderr
    assert "dataset episode 1 (seed" in again.stderr and "dataset episode 2 (seed" in again.stderr
    fig = json.loads(again.stdout.splitlines()[-1])
    assert (fig["episodes"], fig["already_recorded"], fig["dataset_episodes"]) == (2, 1, 3)
    ds = DatasetReader(D)
    seeds = [ds.episode_meta(i)["seed"] for i in range(ds.num_episodes)]
    assert seeds == [episode_seed(5, e) for e in range(3)] and len(set(seeds)) == 3
    before = digest(D)
    done = fake_collect(-1, *cmd)                                    # nothing left to do
    fig = json.loads(done.stdout.splitlines()[-1])
    assert (fig["episodes"], fig["dataset_episodes"]) == (0, 3) and digest(D) == before
    other = fake_collect(-1, "--episodes", 2, "--out", D, "--seed", 6)   # another seed adds 2
    assert json.loads(other.stdout.splitlines()[-1])["dataset_episodes"] == 5


@pytest.mark.slow
def test_collect_rerun_of_a_finished_command_records_nothing(tmp_path):
    """The real run.py collect (no fake): the episode of --seed 5 is there, nothing runs."""
    D = tmp_path / "D"
    ep = reach_episode(np.random.default_rng(0), mode=1, wait_s=0.1, move_s=0.1, hold_s=0.1)
    DatasetWriter(D, task_name="reach", tag_ids=[0]).add_episode(
        ep, scenario_yaml="random_seed: 0\n", seed=episode_seed(5, 0))
    before = digest(D)
    p = run("collect", "--task", "reach", "--episodes", 1, "--out", D, "--seed", 5, "--json")
    assert p.returncode == 0, p.stderr
    fig = json.loads(p.stdout.splitlines()[-1])
    assert (fig["episodes"], fig["already_recorded"], fig["dataset_episodes"]) == (0, 1, 1)
    assert digest(D) == before and p.cpu_seconds < 30, (p.cpu_seconds, p.seconds)  # no episode simulated


# -- two processes on one output, and a full disk (issue 37) ---------------------------------
REWRITER = """
import sys
import pyarrow as pa
from common.io import write_parquet
for i in range(int(sys.argv[2])):   # files of changing size, each written atomically
    n = 10 + (i % 50) * 37
    write_parquet(sys.argv[1], pa.table({"a": list(range(n))}))
"""


def test_a_parquet_file_read_while_another_process_renames_over_it_is_never_torn(tmp_path):
    """common/io.read_parquet beside a process rewriting the file with write_atomic: every
    read sees a whole file (given the path, pyarrow opened it twice, and 1 read in 6 here
    failed with "Page was smaller than expected" between two collects on one dataset)."""
    import pyarrow as pa
    from common.io import read_parquet, write_parquet

    path = tmp_path / "t.parquet"
    write_parquet(path, pa.table({"a": [0]}))
    writer = subprocess.Popen([sys.executable, "-c", REWRITER, str(path), "3000"], cwd=ROOT)
    reads = 0
    try:
        while writer.poll() is None:
            assert read_parquet(path, "file").num_rows > 0
            reads += 1
    finally:
        writer.kill()
        writer.wait()
    assert reads > 100   # the reads overlapped the rewrites


@pytest.mark.slow
def test_two_collects_on_one_dataset_record_each_seed_once(tmp_path):
    D = tmp_path / "D"
    cmd = [sys.executable, "-c", FAKE_COLLECT, "-1", "collect", "--task", "reach", "--episodes", "3",
           "--out", str(D), "--seed", "5", "--json"]
    procs = [subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    ds = DatasetReader(D)
    ds.verify()
    seeds = [ds.episode_meta(i)["seed"] for i in range(ds.num_episodes)]
    assert sorted(seeds) == sorted(episode_seed(5, e) for e in range(3)), seeds


@pytest.mark.slow
def test_two_evals_on_one_directory_record_each_seed_once(tmp_path, ckpt_src):
    out = tmp_path / "E"
    cmd = [sys.executable, "run.py", "eval", "--task", "reach", "--policy", str(ckpt_src), "--trials", "2",
           "--duration", "0.3", "--out", str(out), "--json"]
    procs = [subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    from common.trials import TrialLog
    seeds = [r["seed"] for r in TrialLog(out / "trials.jsonl").records()]
    assert sorted(seeds) == [0, 1], seeds
    assert json.loads((out / "summary.json").read_text())["trials"] == 2


def test_a_first_save_cut_short_by_a_full_disk_leaves_a_way_out(tmp_path, dataset_src, monkeypatch, one_thread):
    """The disk fills after the train state and before the weights: a lone train state is no
    checkpoint, so the same command trains again and its checkpoint loads."""
    import errno

    from policies import checkpoint as ck
    from policies.inference import Policy
    from policies.train import train

    out = tmp_path / "C"
    real = ck.save_model

    def full_disk(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(ck, "save_model", full_disk)
    with pytest.raises(OSError):
        train(str(dataset_src), "flow", str(out), epochs=1, model_config=SMALL, progress=False)
    assert (out / ck.TRAIN_STATE).is_file() and not (out / ck.CONFIG).exists()
    with pytest.raises(UserError, match="without config.json"):
        train(str(dataset_src), "flow", str(out), epochs=1, model_config=SMALL, progress=False, resume=True)
    monkeypatch.setattr(ck, "save_model", real)
    train(str(dataset_src), "flow", str(out), epochs=1, model_config=SMALL, progress=False)
    Policy.load(out, jit=False)


def test_an_errored_trial_is_not_done_and_is_counted_apart(tmp_path):
    from common.trials import TrialLog, summarize
    from diagrams.tasks.reach import reach_summary

    log = TrialLog(tmp_path / "trials.jsonl")
    assert log.append({"seed": 0, "success": False, "error": "ValueError: boom"})
    assert log.append({"seed": 1, "success": True, "error": None})
    assert not log.append({"seed": 1, "success": False, "error": None})   # done already: kept
    assert log.done_seeds() == {1}                    # the error is retried by a rerun
    s = summarize(list(log.latest().values()), extra=reach_summary)
    assert (s["trials"], s["errors"], s["success_rate"]) == (1, 1, 1.0)
    assert log.append({"seed": 0, "success": True, "error": None})        # the retry replaces it
    s = summarize(list(log.latest().values()), extra=reach_summary)
    assert (s["trials"], s["errors"], s["success_rate"]) == (2, 0, 1.0)


@pytest.mark.slow
def test_train_writes_no_bar_into_a_log(tmp_path, dataset_src):
    """stderr not a terminal: no progress bar, so an error: line always stands on a line of
    its own (grep ^error: finds it)."""
    p = run("train", "--dataset", dataset_src, "--method", "flow", "--out", tmp_path / "C", "--epochs", "1")
    assert p.returncode == 0, p.stderr
    assert "\r" not in p.stderr and "step/s" not in p.stderr and "train flow:" not in p.stderr, p.stderr


def test_eval_with_ray_but_no_ray_writes_nothing(tmp_path, ckpt_src, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)     # import ray raises ImportError
    out = tmp_path / "E"
    line = error_line(run_in_process("eval", "--task", "reach", "--policy", ckpt_src, "--trials", "1",
                                     "--ray", "auto", "--out", out))
    assert "--ray needs Ray" in line and not out.exists()
