"""Demonstration datasets in the LeRobotDataset v3 layout, read and written with pyarrow only.

Layout (LeRobot can open it; see docs/policies.md):

    data/chunk-000/file-000.parquet             one file per episode, one row per frame
    meta/info.json                              schema: features with dtype/shape/names,
                                                totals, fps, path templates, our own keys
                                                task_name, tag_ids, effectors, schema_version
    meta/episodes/chunk-000/file-000.parquet    one row per episode: length, tasks, frame
                                                range, file location, scenario_yaml, seed,
                                                stats/<feature>/<mean|std|min|max|count>
    meta/stats.json                             mean/std/min/max/count per numeric feature
    meta/tasks.parquet                          task_index, task (task is the pandas index)

Every file is written to a temporary name and renamed over the old one, data first and
metadata last, so a crash at any point leaves the previously recorded episodes readable
(an orphan data file without metadata is overwritten by the next episode). Appends from
several processes are serialised with a lock file (meta/.lock).

info.json is the one commit point: an episode counts once info.json counts it, and readers
and the next append take only the first total_episodes rows of meta/episodes. stats.json,
renamed just before info.json, is derived: the pooled per-episode stats of those rows. No
order of two renames keeps two files consistent at every crash point, so stats.json carries
its frame count, and a reader that finds a count other than info.json's (a crash between the
two renames) recomputes the stats from the committed rows; the next append rewrites it.

Vectors are parquet fixed-size lists (HF `Sequence(length=k)`), one-number features plain
columns, as LeRobot stores them. Per-frame columns are those of the issue: commands, contact,
τ, tag poses, the encoded `observation.state` (policies.features.encode_state), `action` =
[left pose 7, right pose 7, right contact 1], and whatever extra features the recorder
declares.
"""
from __future__ import annotations

import fcntl
import io
import json
import os
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from common.errors import UserError
from common.io import read_json_object, reading, writing
from policies import features as F

CODEBASE_VERSION = "v3.0"
SCHEMA_VERSION = 1
ROBOT_TYPE = "talos"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"

POSE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz"]
INDEX_COLUMNS = ("index", "episode_index", "frame_index", "task_index")
_DTYPES = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(),
           "int32": pa.int32(), "bool": pa.bool_()}


def _feature(dtype: str, shape: Sequence[int], names) -> dict:
    return {"dtype": dtype, "shape": [int(s) for s in shape], "names": names}


def policy_features(tag_ids: Sequence[int]) -> dict[str, dict]:
    """Features every dataset of this project has (the policy's inputs and targets)."""
    feats = {
        "timestamp": _feature("float32", [1], None),
        "frame_index": _feature("int64", [1], None),
        "episode_index": _feature("int64", [1], None),
        "index": _feature("int64", [1], None),
        "task_index": _feature("int64", [1], None),
    }
    for eff in F.EFFECTORS:
        feats[F.pose_column(eff)] = _feature("float32", [7], POSE_NAMES)
    for eff in F.CONTACT_EFFECTORS:
        feats[F.contact_column(eff)] = _feature("float32", [1], ["contact"])
        feats[F.tau_column(eff)] = _feature("float32", [1], ["tau"])
    for tid in tag_ids:
        feats[F.tag_pose_column(tid)] = _feature("float32", [7], POSE_NAMES)
        feats[F.tag_tau_column(tid)] = _feature("float32", [1], ["tau"])
    feats["observation.state"] = _feature("float32", [F.state_dim(len(tag_ids))],
                                          F.state_names(tag_ids))
    action_names = [f"{e}.{n}" for e in F.EFFECTORS for n in POSE_NAMES]
    action_names += [f"{e}.contact" for e in F.CONTACT_EFFECTORS]
    feats["action"] = _feature("float32", [len(action_names)], action_names)
    return feats


# columns the writer computes itself (it also computes timestamp, state and action when
# the caller leaves them out)
_COMPUTED = set(INDEX_COLUMNS)


def _raw_policy_columns(tag_ids) -> list[str]:
    cols = [F.pose_column(e) for e in F.EFFECTORS]
    cols += [c for e in F.CONTACT_EFFECTORS for c in (F.contact_column(e), F.tau_column(e))]
    cols += [c for t in tag_ids for c in (F.tag_pose_column(t), F.tag_tau_column(t))]
    return cols


# ----------------------------------------------------------------------------- file helpers
def _fsync_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    with writing(path, "file"):           # a full disk or a read-only mount: one error line
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        except OSError:
            tmp.unlink(missing_ok=True)
            raise
        os.replace(tmp, path)   # atomic on POSIX: readers see the old or the new file, never half


def _write_json(path: Path, obj) -> None:
    _fsync_write(path, (json.dumps(obj, indent=2) + "\n").encode())


def _write_table(path: Path, table: pa.Table) -> None:
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="snappy")
    _fsync_write(path, sink.getvalue())


@contextmanager
def _locked(root: Path):
    with writing(root / "meta" / ".lock", "dataset lock file"):
        (root / "meta").mkdir(parents=True, exist_ok=True)
        f = open(root / "meta" / ".lock", "w")
    with f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _column_to_numpy(col: pa.ChunkedArray | pa.Array, shape: Sequence[int]) -> np.ndarray:
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if pa.types.is_fixed_size_list(arr.type):
        return arr.flatten().to_numpy(zero_copy_only=False).reshape(len(arr), *shape)
    if pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        return np.asarray(arr.to_pylist()).reshape(len(arr), *shape)
    return arr.to_numpy(zero_copy_only=False)


def _read_info(root: Path) -> dict:
    path = root / INFO_PATH
    if not path.is_file():
        raise UserError(f"dataset '{root}': no {INFO_PATH}; expected a LeRobotDataset v3 "
                        "directory written by this project's recorder")
    info = read_json_object(path, "dataset metadata")
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise UserError(f"dataset '{root}': codebase_version {info.get('codebase_version')!r}, "
                        f"expected {CODEBASE_VERSION!r} (LeRobotDataset v3)")
    for key in ("task_name", "tag_ids", "effectors", "schema_version", "features"):
        if key not in info:
            raise UserError(f"dataset '{root}': {INFO_PATH} has no '{key}'; expected a dataset "
                            "written by this project's recorder")
    if info["schema_version"] != SCHEMA_VERSION:
        raise UserError(f"dataset '{root}': schema_version {info['schema_version']}, "
                        f"this code reads {SCHEMA_VERSION}")
    for key, kind in (("features", dict), ("tag_ids", list), ("total_episodes", int),
                      ("total_frames", int), ("fps", int), ("data_path", str)):
        if not isinstance(info.get(key), kind) or isinstance(info.get(key), bool):
            raise UserError(f"dataset metadata '{path}': '{key}' is {info.get(key)!r}, expected "
                            f"{_KINDS[kind]}")
    return info


_KINDS = {dict: "an object", list: "a list", int: "an integer", str: "a string"}


def _read_table(path: Path, **kw) -> pa.Table:
    with reading(path, "dataset file"):
        return pq.read_table(path, **kw)


def _read_episodes_table(root: Path) -> pa.Table | None:
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        return None
    return pa.concat_tables([_read_table(f) for f in files])


def _episode_stats(columns: Mapping[str, np.ndarray]) -> dict[str, dict[str, list]]:
    stats = {}
    for name, a in columns.items():
        if a.dtype.kind not in "fiub":
            continue
        x = a.reshape(a.shape[0], -1).astype(np.float64)
        stats[name] = {"min": x.min(0).tolist(), "max": x.max(0).tolist(),
                       "mean": x.mean(0).tolist(), "std": x.std(0).tolist(),
                       "count": [int(x.shape[0])]}
    return stats


def _aggregate_stats(per_episode: list[dict[str, dict[str, list]]]) -> dict:
    """Combine per-episode stats exactly (pooled mean and variance)."""
    out = {}
    for name in per_episode[0]:
        n = np.array([e[name]["count"][0] for e in per_episode], dtype=np.float64)
        mean = np.array([e[name]["mean"] for e in per_episode])
        std = np.array([e[name]["std"] for e in per_episode])
        tot = n.sum()
        m = (n[:, None] * mean).sum(0) / tot
        var = (n[:, None] * (std ** 2 + (mean - m) ** 2)).sum(0) / tot
        out[name] = {"min": np.min([e[name]["min"] for e in per_episode], 0).tolist(),
                     "max": np.max([e[name]["max"] for e in per_episode], 0).tolist(),
                     "mean": m.tolist(), "std": np.sqrt(np.maximum(var, 0)).tolist(),
                     "count": [int(tot)]}
    return out


def _per_episode_stats(table: pa.Table) -> list[dict[str, dict[str, list]]]:
    """The stats/<feature>/<k> columns of meta/episodes, one dict per row."""
    per_ep = [{} for _ in range(table.num_rows)]
    for c in table.column_names:
        if c.startswith("stats/"):
            _, name, k = c.split("/")
            for i, v in enumerate(table[c].to_pylist()):
                per_ep[i].setdefault(name, {})[k] = v
    return per_ep


def _tasks_table(tasks: list[str]) -> pa.Table:
    # pandas metadata makes `pd.read_parquet` (what LeRobot uses) restore `task` as the index.
    pandas_meta = {
        "index_columns": ["task"], "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0",
    }
    schema = pa.schema([("task_index", pa.int64()), ("task", pa.string())],
                       metadata={b"pandas": json.dumps(pandas_meta).encode()})
    return pa.table({"task_index": list(range(len(tasks))), "task": tasks}, schema=schema)


def is_empty_dataset_dir(root: str | os.PathLike) -> bool:
    """True when `root` holds no episode and nothing else: missing, empty, or only what a
    first append killed before its commit leaves (data/ and meta/ without info.json)."""
    root = Path(root)
    if not root.exists():
        return True
    return root.is_dir() and not (root / INFO_PATH).exists() and \
        all(p.name in ("data", "meta") and p.is_dir() for p in root.iterdir())


def _damaged(root: Path):
    raise UserError(f"dataset '{root}': info.json counts more episodes than meta/episodes "
                    "holds; the metadata is damaged, nothing was written")


# ----------------------------------------------------------------------------- writer
class DatasetWriter:
    """Appends episodes to a dataset (creating it on the first episode).

    DatasetWriter(root, task_name="reach", tag_ids=[0],
                  extra_features={"robot.q": ((22,), [joint names]),
                                  "robot.v": ((28,), None, "float64")})

    `extra_features` maps a column name to (shape, names) or (shape, names, dtype) with a
    1-D shape and dtype float32 (default), float64, int64, int32 or bool; the policy ignores
    them. Opening an existing dataset checks it has the same task, tags, effectors, schema
    and features, and raises UserError otherwise, before anything is written.
    """

    def __init__(self, root: str | os.PathLike, *, task_name: str, tag_ids: Sequence[int],
                 extra_features: Mapping[str, tuple] | None = None, fps: int = F.FPS,
                 robot_type: str = ROBOT_TYPE):
        self.root = Path(root)
        if not task_name or not isinstance(task_name, str):
            raise UserError(f"task_name {task_name!r}: expected a non-empty string")
        tag_ids = [int(t) for t in tag_ids]
        if len(set(tag_ids)) != len(tag_ids):
            raise UserError(f"tag_ids {tag_ids}: expected distinct tag ids")
        self.task_name, self.tag_ids, self.fps = task_name, tag_ids, int(fps)
        self.features = policy_features(tag_ids)
        for name, spec in (extra_features or {}).items():
            self.features[name] = self._extra_feature(name, spec)
        self.info = self._new_info(robot_type)
        if self.root.exists() and not self.root.is_dir():
            raise UserError(f"dataset directory '{self.root}' is an existing file: expected a "
                            "new or an existing dataset directory")
        if (self.root / INFO_PATH).is_file():
            self._check_same_schema(_read_info(self.root))
        elif not is_empty_dataset_dir(self.root):
            raise UserError(f"dataset directory '{self.root}' is not empty and holds no "
                            f"{INFO_PATH}: expected a new or an existing dataset directory")

    def _extra_feature(self, name: str, spec) -> dict:
        if name in self.features:
            raise UserError(f"extra feature '{name}': the name is already a policy feature")
        if "/" in name:
            raise UserError(f"extra feature '{name}': names must not contain '/' (LeRobot)")
        if not isinstance(spec, (tuple, list)) or len(spec) not in (2, 3):
            raise UserError(f"extra feature '{name}': expected (shape, names) or "
                            "(shape, names, dtype)")
        shape, names = tuple(int(s) for s in spec[0]), spec[1]
        dtype = spec[2] if len(spec) == 3 else "float32"
        if len(shape) != 1 or shape[0] < 1:
            raise UserError(f"extra feature '{name}': shape {shape}, expected one dimension "
                            "(flatten matrices)")
        if dtype not in _DTYPES:
            raise UserError(f"extra feature '{name}': dtype {dtype!r}, expected one of "
                            f"{sorted(_DTYPES)}")
        if names is not None and len(names) != shape[0]:
            raise UserError(f"extra feature '{name}': {len(names)} names for shape {shape}")
        return _feature(dtype, shape, list(names) if names is not None else None)

    def _new_info(self, robot_type: str) -> dict:
        return {
            "codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
            "total_episodes": 0, "total_frames": 0, "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 500, "fps": self.fps, "splits": {},
            "data_path": DATA_PATH, "video_path": None, "features": self.features,
            "task_name": self.task_name, "tag_ids": self.tag_ids,
            "effectors": list(F.EFFECTORS), "contact_effectors": list(F.CONTACT_EFFECTORS),
            "schema_version": SCHEMA_VERSION,
        }

    def _check_same_schema(self, old: dict) -> None:
        diffs = []
        for key in ("task_name", "tag_ids", "effectors", "schema_version", "fps"):
            if old.get(key) != self.info[key]:
                diffs.append(f"{key} {old.get(key)!r} vs {self.info[key]!r}")
        old_f, new_f = old["features"], self.features
        for name in sorted(set(old_f) | set(new_f)):
            if old_f.get(name) != new_f.get(name):
                diffs.append(f"feature '{name}' {old_f.get(name)} vs {new_f.get(name)}")
        if diffs:
            raise UserError(f"dataset '{self.root}' holds a different task or schema; nothing "
                            f"was written (existing vs new: {'; '.join(diffs[:4])}"
                            f"{'; …' if len(diffs) > 4 else ''})")

    # -- validation -------------------------------------------------------------------
    def _columns(self, frames: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Validate one episode and build every column (nothing is written here)."""
        raw = set(_raw_policy_columns(self.tag_ids))
        missing = sorted(raw - set(frames))
        if missing:
            raise UserError(f"episode lacks column(s) {missing}: every policy signal is "
                            "required")
        allowed = set(self.features) - _COMPUTED
        unknown = sorted(set(frames) - allowed)
        if unknown:
            raise UserError(f"episode has undeclared column(s) {unknown}: declare them in "
                            "extra_features (index columns are written by the writer)")
        lengths = {name: np.shape(v)[0] if np.ndim(v) else None for name, v in frames.items()}
        if None in lengths.values() or len(set(lengths.values())) != 1:
            raise UserError(f"episode columns of different lengths {lengths}: expected (T, ...)"
                            " for every column")
        T = next(iter(lengths.values()))
        if T < 1:
            raise UserError("episode with 0 frames: expected at least one frame")
        cols = {}
        for name, v in frames.items():
            ft = self.features[name]
            a = np.asarray(v)
            if ft["shape"] == [1] and a.ndim == 2 and a.shape[1] == 1:
                a = a[:, 0]
            want = (T,) if ft["shape"] == [1] else (T, *ft["shape"])
            if a.shape != want:
                raise UserError(f"column '{name}' of shape {a.shape}: expected {want}")
            if a.dtype.kind not in "fiub":
                raise UserError(f"column '{name}' of dtype {a.dtype}: expected numbers")
            cols[name] = a.astype(ft["dtype"])
        for name in sorted(raw):
            if not np.all(np.isfinite(cols[name])):
                bad = int(np.argmax((~np.isfinite(cols[name].reshape(T, -1))).any(1)))
                raise UserError(f"column '{name}' holds NaN or inf (first at frame {bad}): "
                                "policy signals must be finite")
            if name.endswith(".pose") or name.endswith(".pose_command"):
                norm = np.linalg.norm(cols[name][:, 3:].astype(np.float64), axis=1)
                if np.any(np.abs(norm - 1) > 1e-2):
                    bad = int(np.argmax(np.abs(norm - 1) > 1e-2))
                    raise UserError(f"column '{name}' frame {bad}: quaternion of norm "
                                    f"{norm[bad]:.3f}, expected unit wxyz quaternions")
        for eff in F.CONTACT_EFFECTORS:
            c = cols[F.contact_column(eff)]
            if not np.all((c == 0) | (c == 1)):
                raise UserError(f"column '{F.contact_column(eff)}': expected 0/1 contact "
                                "commands")
        if "timestamp" not in cols:
            cols["timestamp"] = (np.arange(T) / self.fps).astype(np.float32)
        elif not np.all(np.isfinite(cols["timestamp"])):
            raise UserError("column 'timestamp' holds NaN or inf")
        derived = {
            "observation.state": F.encode_state(cols, tag_ids=self.tag_ids).astype(np.float32),
            "action": np.concatenate(
                [cols[F.pose_column(e)] for e in F.EFFECTORS]
                + [cols[F.contact_column(e)][:, None] for e in F.CONTACT_EFFECTORS], axis=1
            ).astype(np.float32),
        }
        for name, value in derived.items():
            if name in cols and not np.allclose(cols[name], value, atol=1e-4):
                raise UserError(f"column '{name}' differs from the encoding of the policy "
                                "signals: leave it out and the writer computes it")
            cols[name] = value
        return cols

    # -- writing ----------------------------------------------------------------------
    def add_episode(self, frames: Mapping[str, np.ndarray], *, scenario_yaml: str,
                    seed: int) -> int:
        """Validate and append one episode; returns its episode_index.

        frames: column name → (T, ...) array for every policy signal (poses (T, 7), one-
        number signals (T,) or (T, 1)) and any declared extra feature; `timestamp` is
        optional (default frame_index / fps), `observation.state` and `action` are computed.
        """
        if not isinstance(scenario_yaml, str):
            raise UserError("scenario_yaml: expected the scenario as a YAML string")
        cols = self._columns(frames)
        T = len(cols["timestamp"])
        with _locked(self.root):
            # info.json is written last, so its counts are the committed episodes; rows or
            # files beyond them are leftovers of a crash and get overwritten.
            ep, start, episodes = 0, 0, None
            if (self.root / INFO_PATH).is_file():     # another process may have appended
                old = _read_info(self.root)
                self._check_same_schema(old)
                ep, start = int(old["total_episodes"]), int(old["total_frames"])
                episodes = _read_episodes_table(self.root)
                if ep == 0 or episodes is None or episodes.num_rows < ep:
                    episodes = None if ep == 0 else _damaged(self.root)
                else:
                    episodes = episodes.slice(0, ep)
            cols["index"] = np.arange(start, start + T, dtype=np.int64)
            cols["episode_index"] = np.full(T, ep, dtype=np.int64)
            cols["frame_index"] = np.arange(T, dtype=np.int64)
            cols["task_index"] = np.zeros(T, dtype=np.int64)
            chunk, file = divmod(ep, CHUNKS_SIZE)
            _write_table(self.root / DATA_PATH.format(chunk_index=chunk, file_index=file),
                         self._data_table(cols))
            ep_stats = _episode_stats(cols)
            row = {"episode_index": ep, "tasks": [self.task_name], "length": T,
                   "data/chunk_index": chunk, "data/file_index": file,
                   "dataset_from_index": start, "dataset_to_index": start + T,
                   "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                   "scenario_yaml": scenario_yaml, "seed": int(seed)}
            for name, st in ep_stats.items():
                for k, v in st.items():
                    row[f"stats/{name}/{k}"] = v
            new = pa.Table.from_pylist([row], schema=self._episodes_schema(ep_stats))
            table = new if episodes is None else pa.concat_tables(
                [episodes.select(new.schema.names).cast(new.schema), new])
            _write_table(self.root / EPISODES_PATH.format(chunk_index=0, file_index=0), table)
            if not (self.root / TASKS_PATH).is_file():
                _write_table(self.root / TASKS_PATH, _tasks_table([self.task_name]))
            info = dict(self.info, total_episodes=ep + 1, total_frames=start + T,
                        splits={"train": f"0:{ep + 1}"})
            # stats.json runs one episode ahead until info.json is renamed: readers check
            # its count (see the module docstring)
            _write_json(self.root / STATS_PATH, _aggregate_stats(_per_episode_stats(table)))
            _write_json(self.root / INFO_PATH, info)   # last: the episode now counts
        return ep

    def _data_table(self, cols: Mapping[str, np.ndarray]) -> pa.Table:
        arrays, fields = [], []
        for name, ft in self.features.items():
            a = cols[name]
            typ = _DTYPES[ft["dtype"]]
            if ft["shape"] == [1]:
                arr = pa.array(a, type=typ)
            else:
                k = ft["shape"][0]
                arr = pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), type=typ), k)
            arrays.append(arr)
            fields.append(pa.field(name, arr.type))
        return pa.Table.from_arrays(arrays, schema=pa.schema(fields))

    @staticmethod
    def _episodes_schema(ep_stats) -> pa.Schema:
        fields = [("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())),
                  ("length", pa.int64()), ("data/chunk_index", pa.int64()),
                  ("data/file_index", pa.int64()), ("dataset_from_index", pa.int64()),
                  ("dataset_to_index", pa.int64()), ("meta/episodes/chunk_index", pa.int64()),
                  ("meta/episodes/file_index", pa.int64()), ("scenario_yaml", pa.string()),
                  ("seed", pa.int64())]
        for name, st in ep_stats.items():
            for k in st:
                fields.append((f"stats/{name}/{k}",
                               pa.list_(pa.int64() if k == "count" else pa.float64())))
        return pa.schema(fields)


# ----------------------------------------------------------------------------- reader
class LeRobotDataset:
    """Read access to a dataset written by DatasetWriter (or any v3 dataset with our keys).

    ds = LeRobotDataset(root); ds.num_episodes, ds.num_frames, ds.tag_ids, ds.task_name,
    ds.fps, ds.features, ds.stats (of the committed frames), ds.info; ds.episode(i) → {column: np.ndarray (T, ...)}
    (one-number features as (T,)); ds.episode_meta(i) → {length, scenario_yaml, seed, …}.
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        if not self.root.is_dir():
            raise UserError(f"dataset '{self.root}': no such directory")
        self.info = _read_info(self.root)
        self.features: dict[str, dict] = self.info["features"]
        table = _read_episodes_table(self.root)
        n = int(self.info["total_episodes"])
        if table is None or table.num_rows < n:
            raise UserError(f"dataset '{self.root}': info.json counts {n} episodes but "
                            "meta/episodes has fewer; the metadata is damaged")
        committed = table.slice(0, n)
        keep = [c for c in table.column_names if not c.startswith("stats/")]
        self._episodes = committed.select(keep).to_pylist()
        stats_path = self.root / STATS_PATH
        try:
            self.stats = read_json_object(stats_path, "dataset stats")
        except UserError:   # derived data: recomputed below, rewritten by the next append
            self.stats = {}
        if not self.stats or any(st.get("count") != [self.num_frames] for st in self.stats.values()):
            # a crash between the stats.json and info.json renames: the committed rows decide
            per_ep = _per_episode_stats(committed)
            self.stats = _aggregate_stats(per_ep) if per_ep and per_ep[0] else self.stats

    task_name = property(lambda self: self.info["task_name"])
    tag_ids = property(lambda self: [int(t) for t in self.info["tag_ids"]])
    fps = property(lambda self: int(self.info["fps"]))
    num_episodes = property(lambda self: len(self._episodes))
    num_frames = property(lambda self: sum(e["length"] for e in self._episodes))

    def __len__(self) -> int:
        return self.num_episodes

    def __iter__(self):
        return (self.episode(i) for i in range(self.num_episodes))

    def episode_meta(self, i: int) -> dict:
        if not 0 <= i < self.num_episodes:
            raise UserError(f"episode {i}: the dataset '{self.root}' has episodes "
                            f"0..{self.num_episodes - 1}")
        return dict(self._episodes[i])

    def episode(self, i: int, *, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        meta = self.episode_meta(i)
        names = list(self.features) if columns is None else list(columns)
        unknown = [c for c in names if c not in self.features]
        if unknown:
            raise UserError(f"column(s) {unknown} not in dataset '{self.root}'")
        path = self.root / self.info["data_path"].format(
            chunk_index=meta["data/chunk_index"], file_index=meta["data/file_index"])
        table = _read_table(path, columns=sorted(set(names) | {"episode_index"}))
        ep_col = table["episode_index"].to_numpy()
        rows = np.flatnonzero(ep_col == i)          # v3 files may pack several episodes
        if len(rows) != meta["length"]:
            raise UserError(f"dataset '{self.root}': episode {i} has {len(rows)} rows in "
                            f"{path.name}, metadata says {meta['length']}")
        table = table.slice(int(rows[0]), len(rows))
        out = {}
        for c in names:
            shape = self.features[c]["shape"]
            a = _column_to_numpy(table[c], [] if shape == [1] else shape)
            out[c] = a
        return out

    def __repr__(self) -> str:
        return (f"LeRobotDataset('{self.root}', task={self.task_name!r}, tags={self.tag_ids}, "
                f"episodes={self.num_episodes}, frames={self.num_frames})")
