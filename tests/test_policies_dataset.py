"""Dataset writer and reader (policies/dataset/): LeRobot v3 layout, appends, errors."""
import hashlib
import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest

from common.errors import UserError
from policies import features
from policies.dataset import DatasetReader, DatasetWriter
from policies.synthetic import reach_episode

EXTRA = {"robot.q": ((3,), ["a", "b", "c"], "float64"), "contact.force": ((1,), None)}


def _episode(rng, mode=1, T_hold=0.5, extra=True):
    ep = reach_episode(rng, mode=mode, wait_s=0.3, move_s=0.5, hold_s=T_hold)
    if extra:
        T = len(ep[features.pose_column("left_hand")])
        ep["robot.q"] = rng.normal(size=(T, 3))
        ep["contact.force"] = rng.normal(size=(T, 1))
    return ep


def _digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name != ".lock":
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_write_read_round_trip_and_lerobot_layout(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "ds"
    w = DatasetWriter(root, task_name="reach", tag_ids=[0], extra_features=EXTRA)
    eps = [_episode(rng, mode=m) for m in (1, -1, 1)]
    for i, ep in enumerate(eps):
        assert w.add_episode(ep, scenario_yaml=f"seed: {i}\n", seed=100 + i) == i
    ds = DatasetReader(root)
    assert (ds.num_episodes, ds.task_name, ds.tag_ids, ds.fps) == (3, "reach", [0], 100)
    T = len(eps[0]["timestamp"] if "timestamp" in eps[0] else eps[0][features.pose_column("left_hand")])
    assert ds.num_frames == 3 * T
    got = ds.episode(1)
    for k, v in eps[1].items():
        assert np.allclose(got[k], np.asarray(v).reshape(got[k].shape)), k
    assert got["robot.q"].dtype == np.float64 and got["contact.force"].shape == (T,)
    assert np.array_equal(got["index"], np.arange(T, 2 * T))
    assert np.array_equal(got["episode_index"], np.full(T, 1))
    assert np.allclose(got["timestamp"], np.arange(T) / 100)
    assert np.allclose(got["observation.state"], features.encode_state(eps[1], tag_ids=[0]), atol=1e-6)
    assert np.allclose(got["action"][:, 7:14], eps[1][features.pose_column("right_hand")])
    meta = ds.episode_meta(2)
    assert (meta["scenario_yaml"], meta["seed"], meta["length"]) == ("seed: 2\n", 102, T)
    assert (meta["dataset_from_index"], meta["dataset_to_index"]) == (2 * T, 3 * T)

    # LeRobot v3 files and keys
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["robot_type"] == "talos"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 3 * T, 1)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    for key in ("task_name", "tag_ids", "effectors", "schema_version", "chunks_size", "fps"):
        assert key in info
    table = pq.read_table(root / "data/chunk-000/file-001.parquet")
    assert set(table.column_names) == set(info["features"])       # every column is described
    for name, ft in info["features"].items():
        assert set(ft) == {"dtype", "shape", "names"}
        typ = table.schema.field(name).type
        assert (ft["shape"] == [1]) == (not hasattr(typ, "list_size")), name
        if ft["shape"] != [1]:
            assert typ.list_size == ft["shape"][0]
    assert info["features"]["observation.state"]["names"] == features.state_names([0])
    ep_table = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet")
    for col in ("episode_index", "length", "tasks", "dataset_from_index", "dataset_to_index",
                "data/chunk_index", "data/file_index", "scenario_yaml", "seed"):
        assert col in ep_table.column_names
    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert tasks.to_pydict() == {"task_index": [0], "task": ["reach"]}
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    stats = json.loads((root / "meta/stats.json").read_text())
    all_tau = np.concatenate([e[features.tau_column("right_hand")] for e in eps])
    st = stats[features.tau_column("right_hand")]
    assert st["count"] == [3 * T]
    assert st["mean"][0] == pytest.approx(all_tau.mean(), rel=1e-5)
    assert st["std"][0] == pytest.approx(all_tau.std(), rel=1e-4)
    assert st["max"][0] == pytest.approx(all_tau.max())
    assert len(stats["observation.state"]["mean"]) == 30
    # no temporary files are left behind
    assert not [p for p in root.rglob("*.tmp*")]


def test_append_with_another_task_or_schema_fails_and_writes_nothing(tmp_path):
    rng = np.random.default_rng(1)
    root = tmp_path / "ds"
    DatasetWriter(root, task_name="reach", tag_ids=[0], extra_features=EXTRA).add_episode(
        _episode(rng), scenario_yaml="a: 1\n", seed=0)
    before = _digest(root)
    for kwargs, match in [({"task_name": "tbox", "tag_ids": [0], "extra_features": EXTRA}, "task_name"),
                          ({"task_name": "reach", "tag_ids": [0, 1], "extra_features": EXTRA}, "tag_ids"),
                          ({"task_name": "reach", "tag_ids": [0]}, "robot.q"),
                          ({"task_name": "reach", "tag_ids": [0],
                            "extra_features": {**EXTRA, "robot.q": ((4,), None, "float64")}},
                           "robot.q")]:
        with pytest.raises(UserError, match=match):
            DatasetWriter(root, **kwargs)
        assert _digest(root) == before
    # a writer opened before another process changed the schema is refused at append time
    w = DatasetWriter(root, task_name="reach", tag_ids=[0], extra_features=EXTRA)
    info = json.loads((root / "meta/info.json").read_text())
    info["task_name"] = "dishwasher"
    (root / "meta/info.json").write_text(json.dumps(info))
    changed = _digest(root)
    with pytest.raises(UserError, match="task_name"):
        w.add_episode(_episode(rng), scenario_yaml="", seed=1)
    assert _digest(root) == changed
    # a directory with other files is not taken for a dataset
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(UserError, match="not empty"):
        DatasetWriter(tmp_path / "other", task_name="reach", tag_ids=[0])


@pytest.mark.parametrize("break_it, match", [
    (lambda ep: ep.pop(features.tag_tau_column(0)), "tag_0.tau"),
    (lambda ep: ep.__setitem__("surprise", np.zeros(len(ep["robot.q"]))), "surprise"),
    (lambda ep: ep[features.pose_column("right_hand")].__setitem__((5, 0), np.nan), "NaN"),
    (lambda ep: ep.__setitem__(features.pose_column("left_hand"), ep[features.pose_column("left_hand")][:, :6]),
     "left_hand.pose_command"),
    (lambda ep: ep.__setitem__("robot.q", ep["robot.q"][:-1]), "lengths"),
    (lambda ep: ep[features.contact_column("right_hand")].__setitem__(3, 0.5), "0/1"),
    (lambda ep: ep[features.tag_pose_column(0)].__setitem__((2, slice(3, 7)), 0.0), "quaternion"),
])
def test_bad_episode_is_refused_and_earlier_episodes_stay_intact(tmp_path, break_it, match):
    rng = np.random.default_rng(2)
    root = tmp_path / "ds"
    w = DatasetWriter(root, task_name="reach", tag_ids=[0], extra_features=EXTRA)
    first = _episode(rng)
    w.add_episode(first, scenario_yaml="", seed=0)
    before = _digest(root)
    bad = {k: np.array(v, copy=True) for k, v in _episode(rng, mode=-1).items()}
    break_it(bad)
    with pytest.raises(UserError, match=match):
        w.add_episode(bad, scenario_yaml="", seed=1)
    assert _digest(root) == before
    ds = DatasetReader(root)
    assert ds.num_episodes == 1
    assert np.allclose(ds.episode(0)[features.pose_column("right_hand")], first[features.pose_column("right_hand")])
    assert w.add_episode(_episode(rng), scenario_yaml="", seed=2) == 1     # still appendable


def test_crash_leftovers_do_not_hide_or_corrupt_recorded_episodes(tmp_path):
    rng = np.random.default_rng(3)
    root = tmp_path / "ds"
    w = DatasetWriter(root, task_name="reach", tag_ids=[0])
    ep0 = _episode(rng, extra=False)
    w.add_episode(ep0, scenario_yaml="", seed=0)
    # a crash while writing episode 1: half a temporary file and an orphan data file
    (root / "data/chunk-000/file-001.parquet.tmp999").write_bytes(b"PAR1 half")
    (root / "data/chunk-000/file-001.parquet").write_bytes(b"garbage")
    ds = DatasetReader(root)
    assert ds.num_episodes == 1
    assert np.allclose(ds.episode(0)[features.tau_column("right_hand")], ep0[features.tau_column("right_hand")])
    ep1 = _episode(rng, mode=-1, extra=False)
    assert DatasetWriter(root, task_name="reach", tag_ids=[0]).add_episode(
        ep1, scenario_yaml="", seed=1) == 1
    ds = DatasetReader(root)
    assert ds.num_episodes == 2
    assert np.allclose(ds.episode(1)[features.pose_column("right_hand")], ep1[features.pose_column("right_hand")])


class Crash(Exception):
    pass


@pytest.mark.parametrize("k, file", [(1, "data/chunk-000/file-001.parquet"),
                                     (2, "meta/episodes/chunk-000/file-000.parquet"),
                                     (3, "meta/stats.json"), (4, "meta/info.json")])
def test_a_crash_at_any_file_replacement_leaves_stats_consistent_with_the_count(tmp_path, monkeypatch, k, file):
    rng = np.random.default_rng(5)
    root = tmp_path / "ds"
    eps = [_episode(rng, mode=m, extra=False) for m in (1, -1, 1)]
    T = len(eps[0][features.pose_column("left_hand")])
    tau = features.tau_column("right_hand")
    DatasetWriter(root, task_name="reach", tag_ids=[0]).add_episode(eps[0], scenario_yaml="", seed=0)
    calls, real_replace = [], os.replace

    def crash_on_kth(src, dst):
        calls.append(dst)
        if len(calls) == k:
            raise Crash(f"crash before replacing {dst}")
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash_on_kth)
    with pytest.raises(Crash):
        DatasetWriter(root, task_name="reach", tag_ids=[0]).add_episode(eps[1], scenario_yaml="", seed=1)
    monkeypatch.setattr(os, "replace", real_replace)
    assert calls[-1] == root / file   # the crash hit the file this case is about

    def check(n):
        ds = DatasetReader(root)
        assert (ds.num_episodes, ds.num_frames, ds.info["total_frames"]) == (n, n * T, n * T)
        counts = {name: st["count"] for name, st in ds.stats.items()}
        assert counts and all(c == [n * T] for c in counts.values()), \
            f"stats count {counts[tau]} frames, num_frames {ds.num_frames}"
        committed = np.concatenate([e[tau] for e in [eps[0], eps[2]][:n]])
        assert ds.stats[tau]["mean"][0] == pytest.approx(committed.mean(), rel=1e-5)

    check(1)
    assert DatasetWriter(root, task_name="reach", tag_ids=[0]).add_episode(
        eps[2], scenario_yaml="", seed=2) == 1
    check(2)
    assert np.allclose(DatasetReader(root).episode(1)[tau], eps[2][tau])


def test_reader_errors_name_the_dataset(tmp_path):
    with pytest.raises(UserError, match="no such directory"):
        DatasetReader(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="info.json"):
        DatasetReader(tmp_path / "empty")
    root = tmp_path / "ds"
    DatasetWriter(root, task_name="reach", tag_ids=[0]).add_episode(
        _episode(np.random.default_rng(4), extra=False), scenario_yaml="", seed=0)
    with pytest.raises(UserError, match="episode 3"):
        DatasetReader(root).episode(3)
    info = json.loads((root / "meta/info.json").read_text())
    (root / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(UserError, match="v2.1"):
        DatasetReader(root)


def _append_worker(root, seed, n, barrier):
    rng = np.random.default_rng(seed)
    eps = [_episode(rng) for _ in range(n)]
    barrier.wait()  # both processes append at the same moment
    w = DatasetWriter(root, task_name="reach", tag_ids=[0], extra_features=EXTRA)
    for i, ep in enumerate(eps):
        w.add_episode(ep, scenario_yaml=f"seed: {seed}\n", seed=seed * 100 + i)


@pytest.mark.slow
def test_two_processes_appending_at_once_lose_nothing(tmp_path):
    """The writer's lock serialises appends: every episode of both processes is committed
    once, with consecutive indices, and the stats count every frame."""
    import multiprocessing as mp

    root = tmp_path / "ds"
    DatasetWriter(root, task_name="reach", tag_ids=[0], extra_features=EXTRA).add_episode(
        _episode(np.random.default_rng(9)), scenario_yaml="seed: 9\n", seed=9)
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(2)
    procs = [ctx.Process(target=_append_worker, args=(str(root), s, 3, barrier)) for s in (1, 2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    ds = DatasetReader(root)
    assert ds.num_episodes == 7
    seeds = sorted(ds.episode_meta(i)["seed"] for i in range(7))
    assert seeds == [9, 100, 101, 102, 200, 201, 202]
    starts = [ds.episode_meta(i)["dataset_from_index"] for i in range(7)]
    ends = [ds.episode_meta(i)["dataset_to_index"] for i in range(7)]
    assert starts[0] == 0 and all(s == e for s, e in zip(starts[1:], ends[:-1]))
    for i in range(7):
        assert np.array_equal(ds.episode(i, columns=["episode_index"])["episode_index"],
                              np.full(ds.episode_meta(i)["length"], i))
    on_disk = json.loads((root / "meta" / "stats.json").read_text())
    assert all(st["count"] == [ds.num_frames] for st in on_disk.values())


THREADS_OF_A_WRITE_AND_READ = r"""
import os, sys
import numpy as np
import pyarrow as pa
from policies.dataset import DatasetReader, DatasetWriter
from policies.synthetic import reach_episode

def threads():
    return len(os.listdir("/proc/self/task"))

pa.array(np.zeros(1000))                 # jemalloc's background thread starts on first use
before = threads()
w = DatasetWriter(sys.argv[1], task_name="reach", tag_ids=[0])
w.add_episode(reach_episode(np.random.default_rng(0), mode=1, wait_s=0.3, move_s=0.5, hold_s=0.2),
              scenario_yaml="random_seed: 0\n", seed=0)
ds = DatasetReader(sys.argv[1])
ds.verify()
ds.episode(0)
print(threads() - before)
"""


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads in /proc")
def test_writing_and_reading_a_dataset_starts_no_native_thread(tmp_path):
    """No thread pool of Arrow's runs after a dataset is written and read: its workers, still
    alive when the interpreter exits, abort the process ("terminate called without an active
    exception", exit -6) after `collect` has done its work. pq.read_table started the pool
    even with use_threads=False (common/io.read_parquet)."""
    import subprocess
    import sys
    from pathlib import Path

    p = subprocess.run([sys.executable, "-c", THREADS_OF_A_WRITE_AND_READ, str(tmp_path / "ds")],
                       cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split()[-1] == "0", "threads started by writing and reading a dataset: " + p.stdout
