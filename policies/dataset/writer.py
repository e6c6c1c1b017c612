"""Appending episodes to a dataset (policies/dataset/metadata.py gives the layout).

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

A video feature's mp4 (policies/dataset/video.py) is encoded to a temporary name and renamed
right after the episode's data file, before any metadata names it: an interrupted append
leaves at most an orphan mp4 that no committed episode references, overwritten by the next.
"""
from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyarrow as pa

from common.errors import UserError
from common.io import file_sha256, write_json, write_parquet, writing
from policies import features
from policies.dataset.metadata import (CHUNKS_SIZE, CODEBASE_VERSION, DATA_PATH, DTYPES,
                                       EPISODES_PATH, INDEX_COLUMNS, INFO_PATH, ROBOT_TYPE,
                                       SCHEMA_VERSION, STATS_PATH, TASKS_PATH, feature_spec,
                                       is_empty_dataset_dir, policy_features, read_episodes_table,
                                       read_info)
from policies.dataset.stats import aggregate_stats, episode_stats, per_episode_stats
from policies.dataset import video

# the caller leaves them out)
_COMPUTED = set(INDEX_COLUMNS)


def _raw_policy_columns(tag_ids) -> list[str]:
    cols = [features.pose_column(e) for e in features.EFFECTORS]
    cols += [c for e in features.CONTACT_EFFECTORS
             for c in (features.contact_column(e), features.tau_column(e))]
    cols += [c for t in tag_ids
             for c in (features.tag_pose_column(t), features.tag_tau_column(t))]
    return cols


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


def _encoded(cols: Mapping[str, np.ndarray], tag_ids) -> dict[str, np.ndarray]:
    """The policy's input and target columns, from the raw signals of one episode."""
    return {
        "observation.state": features.encode_state(cols, tag_ids=tag_ids).astype(np.float32),
        "action": np.concatenate(
            [cols[features.pose_column(e)] for e in features.EFFECTORS]
            + [cols[features.contact_column(e)][:, None] for e in features.CONTACT_EFFECTORS],
            axis=1).astype(np.float32),
    }


def _damaged(root: Path):
    raise UserError(f"dataset '{root}': info.json counts more episodes than meta/episodes "
                    "holds; the metadata is damaged, nothing was written")


class DatasetWriter:
    """Appends episodes to a dataset (creating it on the first episode).

    DatasetWriter(root, task_name="reach", tag_ids=[0],
                  extra_features={"robot.q": ((22,), [joint names]),
                                  "robot.v": ((28,), None, "float64")})

    `extra_features` maps a column name to (shape, names) or (shape, names, dtype) with a
    1-D shape and dtype float32 (default), float64, int64, int32 or bool; the policy ignores
    them. Opening an existing dataset checks it has the same task, tags, effectors, schema
    and features, and raises UserError otherwise, before anything is written.

    `videos` maps a video feature's name to its image size (height, width): RGB images,
    stored as mp4 (policies/dataset/video.py), given to add_episode with their times.
    """

    def __init__(self, root: str | os.PathLike, *, task_name: str, tag_ids: Sequence[int],
                 extra_features: Mapping[str, tuple] | None = None, fps: int = features.FPS,
                 robot_type: str = ROBOT_TYPE, videos: Mapping[str, tuple] | None = None):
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
        for name, size in (videos or {}).items():
            self.features[name] = self._video_feature(name, size)
        self.video_keys = [n for n, ft in self.features.items() if ft["dtype"] == "video"]
        self.info = self._new_info(robot_type)
        if self.root.exists() and not self.root.is_dir():
            raise UserError(f"dataset directory '{self.root}' is an existing file: expected a "
                            "new or an existing dataset directory")
        if (self.root / INFO_PATH).is_file():
            self._check_same_schema(read_info(self.root))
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
        if dtype not in DTYPES:
            raise UserError(f"extra feature '{name}': dtype {dtype!r}, expected one of "
                            f"{sorted(DTYPES)}")
        if names is not None and len(names) != shape[0]:
            raise UserError(f"extra feature '{name}': {len(names)} names for shape {shape}")
        return feature_spec(dtype, shape, list(names) if names is not None else None)

    def _video_feature(self, name: str, size) -> dict:
        if name in self.features:
            raise UserError(f"video feature '{name}': the name is already a feature")
        if "/" in name:
            raise UserError(f"video feature '{name}': names must not contain '/' (LeRobot)")
        if len(tuple(size)) != 2 or not all(int(s) >= 1 for s in size):
            raise UserError(f"video feature '{name}': size {size}, expected (height, width)")
        video.require_av(f"video feature '{name}'")     # before anything is recorded
        h, w = (int(s) for s in size)
        return video.video_feature(h, w, video.stream_info(h, w, self.fps))

    def _new_info(self, robot_type: str) -> dict:
        return {
            "codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
            "total_episodes": 0, "total_frames": 0, "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 500, "fps": self.fps, "splits": {},
            "data_path": DATA_PATH, "video_path": video.VIDEO_PATH if self.video_keys else None,
            "features": self.features,
            "task_name": self.task_name, "tag_ids": self.tag_ids,
            "effectors": list(features.EFFECTORS),
            "contact_effectors": list(features.CONTACT_EFFECTORS),
            "schema_version": SCHEMA_VERSION,
        }

    def _check_same_schema(self, old: dict) -> None:
        old_videos = sorted(n for n, ft in old["features"].items() if ft.get("dtype") == "video")
        if old_videos != sorted(self.video_keys):
            raise UserError(f"dataset '{self.root}' has video features {old_videos}, this recording "
                            f"{sorted(self.video_keys)}: a dataset holds episodes with the same "
                            "videos or none; nothing was written")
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
        allowed = set(self.features) - _COMPUTED - set(self.video_keys)
        unknown = sorted(set(frames) - allowed)
        if unknown:
            raise UserError(f"episode has undeclared column(s) {unknown}: declare them in "
                            "extra_features (index columns are written by the writer; videos "
                            "go in add_episode's `videos`)")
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
        for eff in features.CONTACT_EFFECTORS:
            c = cols[features.contact_column(eff)]
            if not np.all((c == 0) | (c == 1)):
                raise UserError(f"column '{features.contact_column(eff)}': expected 0/1 contact "
                                "commands")
        if "timestamp" not in cols:
            cols["timestamp"] = (np.arange(T) / self.fps).astype(np.float32)
        elif not np.all(np.isfinite(cols["timestamp"])):
            raise UserError("column 'timestamp' holds NaN or inf")
        for name, value in _encoded(cols, self.tag_ids).items():
            if name in cols and not np.allclose(cols[name], value, atol=1e-4):
                raise UserError(f"column '{name}' differs from the encoding of the policy "
                                "signals: leave it out and the writer computes it")
            cols[name] = value
        return cols

    # -- writing ----------------------------------------------------------------------
    def _videos(self, videos, timestamps: np.ndarray) -> dict:
        """Validate the episode's videos: {key: (images, image of each frame, stats)}.
        `timestamps`: the frames' times in float64 (the column is float32)."""
        videos = dict(videos or {})
        if sorted(videos) != sorted(self.video_keys):
            raise UserError(f"episode videos {sorted(videos)}: expected the declared video "
                            f"features {sorted(self.video_keys)}")
        # LeRobot decodes the video frame nearest to a row's timestamp (within 1e-4 s), and
        # video frame i is at i / fps
        if videos and np.abs(timestamps - np.arange(len(timestamps)) / self.fps).max() > 1e-4:
            raise UserError(f"episode timestamps: a dataset with videos needs frame i at i / fps "
                            f"= i / {self.fps} s (LeRobot finds a video frame by its timestamp)")
        out = {}
        for key, pair in videos.items():
            if not isinstance(pair, (tuple, list)) or len(pair) != 2:
                raise UserError(f"video '{key}': expected (times, images)")
            times, images = pair
            if len(times) != len(images):
                raise UserError(f"video '{key}': {len(times)} times for {len(images)} images")
            video.check_images(images, self.features[key]["shape"], key=key)
            idx = video.hold_indices(times, timestamps, key=key)
            out[key] = (images, idx, video.image_stats(images, idx))
        return out

    def add_episode(self, frames: Mapping[str, np.ndarray], *, scenario_yaml: str,
                    seed: int, videos: Mapping[str, tuple] | None = None) -> int:
        """Validate and append one episode; returns its episode_index, or None when the
        dataset already holds an episode of `seed` (recorded meanwhile by another process).

        frames: column name → (T, ...) array for every policy signal (poses (T, 7), one-
        number signals (T,) or (T, 1)) and any declared extra feature; `timestamp` is
        optional (default frame_index / fps), `observation.state` and `action` are computed.
        videos: for each declared video feature, (times (N,), N RGB uint8 images (h, w, 3)):
        the camera's images and when each was taken; frame i shows the latest image at its
        timestamp (policies/dataset/video.py).
        """
        if not isinstance(scenario_yaml, str):
            raise UserError("scenario_yaml: expected the scenario as a YAML string")
        cols = self._columns(frames)
        T = len(cols["timestamp"])
        prepared = self._videos(videos, np.asarray(frames["timestamp"], np.float64)
                                if "timestamp" in frames else np.arange(T) / self.fps)
        with _locked(self.root):
            # info.json is written last, so its counts are the committed episodes; rows or
            # files beyond them are leftovers of a crash and get overwritten.
            ep, start, episodes = 0, 0, None
            if (self.root / INFO_PATH).is_file():     # another process may have appended
                old = read_info(self.root)
                self._check_same_schema(old)
                ep, start = int(old["total_episodes"]), int(old["total_frames"])
                episodes = read_episodes_table(self.root)
                if ep == 0 or episodes is None or episodes.num_rows < ep:
                    episodes = None if ep == 0 else _damaged(self.root)
                else:
                    episodes = episodes.slice(0, ep)
            cols["index"] = np.arange(start, start + T, dtype=np.int64)
            cols["episode_index"] = np.full(T, ep, dtype=np.int64)
            cols["frame_index"] = np.arange(T, dtype=np.int64)
            cols["task_index"] = np.zeros(T, dtype=np.int64)
            if episodes is not None and int(seed) in episodes.column("seed").to_pylist():
                return None   # another process recorded this seed meanwhile: never twice
            chunk, file = divmod(ep, CHUNKS_SIZE)
            data_file = self.root / DATA_PATH.format(chunk_index=chunk, file_index=file)
            write_parquet(data_file, self._data_table(cols))
            ep_stats = episode_stats(cols)
            row = {"episode_index": ep, "tasks": [self.task_name], "length": T,
                   "data/chunk_index": chunk, "data/file_index": file,
                   "dataset_from_index": start, "dataset_to_index": start + T,
                   "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                   "scenario_yaml": scenario_yaml, "seed": int(seed),
                   "data/sha256": file_sha256(data_file)}
            for key, (images, idx, stats) in prepared.items():   # before any metadata names it
                video.encode(self.root / video.VIDEO_PATH.format(
                    video_key=key, chunk_index=chunk, file_index=file), images, idx, self.fps)
                row |= {f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": file,
                        f"videos/{key}/from_timestamp": 0.0,
                        f"videos/{key}/to_timestamp": T / self.fps}
                ep_stats[key] = stats
            for name, st in ep_stats.items():
                for k, v in st.items():
                    row[f"stats/{name}/{k}"] = v
            new = pa.Table.from_pylist([row], schema=self._episodes_schema(ep_stats, self.video_keys))
            if episodes is not None and "data/sha256" not in episodes.column_names:   # older datasets
                episodes = episodes.append_column("data/sha256", pa.nulls(episodes.num_rows, pa.string()))
            table = new if episodes is None else pa.concat_tables(
                [episodes.select(new.schema.names).cast(new.schema), new])
            write_parquet(self.root / EPISODES_PATH.format(chunk_index=0, file_index=0), table)
            if not (self.root / TASKS_PATH).is_file():
                write_parquet(self.root / TASKS_PATH, _tasks_table([self.task_name]))
            info = dict(self.info, total_episodes=ep + 1, total_frames=start + T,
                        splits={"train": f"0:{ep + 1}"})
            # stats.json runs one episode ahead until info.json is renamed: readers check
            # its count (see the module docstring)
            write_json(self.root / STATS_PATH, video.lerobot_stats(
                aggregate_stats(per_episode_stats(table)), self.features))
            write_json(self.root / INFO_PATH, info)   # last: the episode now counts
        return ep

    def _data_table(self, cols: Mapping[str, np.ndarray]) -> pa.Table:
        arrays, fields = [], []
        for name, ft in self.features.items():
            if ft["dtype"] == "video":      # in videos/, not in the data files
                continue
            a = cols[name]
            typ = DTYPES[ft["dtype"]]
            if ft["shape"] == [1]:
                arr = pa.array(a, type=typ)
            else:
                k = ft["shape"][0]
                arr = pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), type=typ), k)
            arrays.append(arr)
            fields.append(pa.field(name, arr.type))
        return pa.Table.from_arrays(arrays, schema=pa.schema(fields))

    @staticmethod
    def _episodes_schema(ep_stats, video_keys=()) -> pa.Schema:
        fields = [("episode_index", pa.int64()), ("tasks", pa.list_(pa.string())),
                  ("length", pa.int64()), ("data/chunk_index", pa.int64()),
                  ("data/file_index", pa.int64()), ("dataset_from_index", pa.int64()),
                  ("dataset_to_index", pa.int64()), ("meta/episodes/chunk_index", pa.int64()),
                  ("meta/episodes/file_index", pa.int64()), ("scenario_yaml", pa.string()),
                  ("seed", pa.int64()), ("data/sha256", pa.string())]
        for key in video_keys:
            fields += [(f"videos/{key}/chunk_index", pa.int64()),
                       (f"videos/{key}/file_index", pa.int64()),
                       (f"videos/{key}/from_timestamp", pa.float64()),
                       (f"videos/{key}/to_timestamp", pa.float64())]
        for name, st in ep_stats.items():
            for k in st:
                fields.append((f"stats/{name}/{k}",
                               pa.list_(pa.int64() if k == "count" else pa.float64())))
        return pa.schema(fields)

