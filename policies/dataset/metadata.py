"""The dataset's on-disk layout (LeRobotDataset v3, written and read with pyarrow only):
its paths, the features every dataset of this project has, and meta/info.json.

Layout (LeRobot 0.4 opens it; see docs/policies.md):

    data/chunk-000/file-000.parquet             one file per episode, one row per frame
    meta/info.json                              schema: features with dtype/shape/names,
                                                totals, fps, path templates, our own keys
                                                task_name, tag_ids, effectors, schema_version
    meta/episodes/chunk-000/file-000.parquet    one row per episode: length, tasks, frame
                                                range, file location, scenario_yaml, seed,
                                                stats/<feature>/<mean|std|min|max|count>
    meta/stats.json                             mean/std/min/max/count per numeric feature
    meta/tasks.parquet                          task_index, task (task is the pandas index)
    videos/<key>/chunk-000/file-000.mp4         a video feature's mp4, one per episode (only
                                                with `collect --record-camera`; video.py)

Vectors are parquet fixed-size lists (HF `Sequence(length=k)`), one-number features plain
columns, as LeRobot stores them. Per-frame columns: commands, contact, τ, tag poses, the
encoded `observation.state` (policies.features.encode_state), `action` = [left pose 7, right
pose 7, right contact 1], and whatever extra features the recorder declares.
"""
from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import pyarrow as pa

from common.errors import UserError
from common.io import read_json_object, read_parquet
from policies import features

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
DTYPES = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(),
          "int32": pa.int32(), "bool": pa.bool_()}


def feature_spec(dtype: str, shape: Sequence[int], names) -> dict:
    """One entry of info.json's `features`, as LeRobot writes it."""
    return {"dtype": dtype, "shape": [int(s) for s in shape], "names": names}


def policy_features(tag_ids: Sequence[int]) -> dict[str, dict]:
    """Features every dataset of this project has (the policy's inputs and targets)."""
    feats = {
        "timestamp": feature_spec("float32", [1], None),
        "frame_index": feature_spec("int64", [1], None),
        "episode_index": feature_spec("int64", [1], None),
        "index": feature_spec("int64", [1], None),
        "task_index": feature_spec("int64", [1], None),
    }
    for eff in features.EFFECTORS:
        feats[features.pose_column(eff)] = feature_spec("float32", [7], POSE_NAMES)
    for eff in features.CONTACT_EFFECTORS:
        feats[features.contact_column(eff)] = feature_spec("float32", [1], ["contact"])
        feats[features.tau_column(eff)] = feature_spec("float32", [1], ["tau"])
    for tid in tag_ids:
        feats[features.tag_pose_column(tid)] = feature_spec("float32", [7], POSE_NAMES)
        feats[features.tag_tau_column(tid)] = feature_spec("float32", [1], ["tau"])
    feats["observation.state"] = feature_spec("float32", [features.state_dim(len(tag_ids))],
                                              features.state_names(tag_ids))
    action_names = [f"{e}.{n}" for e in features.EFFECTORS for n in POSE_NAMES]
    action_names += [f"{e}.contact" for e in features.CONTACT_EFFECTORS]
    feats["action"] = feature_spec("float32", [len(action_names)], action_names)
    return feats


def read_info(root: Path) -> dict:
    """meta/info.json, checked to be one this code wrote (UserError naming what is not)."""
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
    _check_values(info, path)
    videos = [n for n, ft in info["features"].items() if isinstance(ft, dict) and ft.get("dtype") == "video"]
    if videos and not isinstance(info.get("video_path"), str):
        raise UserError(f"dataset metadata '{path}': video features {videos} but 'video_path' is "
                        f"{info.get('video_path')!r}, expected a path template string")
    return info


_KINDS = {dict: "an object", list: "a list", int: "an integer", str: "a string"}


def _check_values(info: dict, path: Path) -> None:
    """Counts, paths, tags and features that make sense, before any file is touched."""
    def bad(key, expected):
        raise UserError(f"dataset metadata '{path}': '{key}' is {info.get(key)!r}, expected {expected}")

    for key in ("total_episodes", "total_frames"):
        if info[key] < 0:
            bad(key, "a count ≥ 0")
    if info["fps"] < 1:
        bad("fps", "frames per second ≥ 1")
    if "chunks_size" in info and not (isinstance(info["chunks_size"], int) and info["chunks_size"] >= 1):
        bad("chunks_size", "an integer ≥ 1")
    if not all(isinstance(t, int) and not isinstance(t, bool) and t >= 0 for t in info["tag_ids"]):
        bad("tag_ids", "a list of tag ids (integers ≥ 0)")
    if not isinstance(info["task_name"], str) or not info["task_name"]:
        bad("task_name", "a task name")
    data_path = info["data_path"]
    try:
        rel = Path(data_path.format(chunk_index=0, file_index=0))
    except (KeyError, IndexError, ValueError):
        rel = None
    if rel is None or rel.is_absolute() or ".." in rel.parts or "{chunk_index" not in data_path \
            or "{file_index" not in data_path or rel.suffix != ".parquet":
        bad("data_path", f"a relative parquet path template with {{chunk_index}} and {{file_index}} "
                         f"(this project writes {DATA_PATH!r})")
    for name, ft in info["features"].items():
        shape = ft.get("shape") if isinstance(ft, dict) else None
        if not (isinstance(ft, dict) and isinstance(ft.get("dtype"), str) and isinstance(shape, list)
                and shape and all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in shape)):
            raise UserError(f"dataset metadata '{path}': feature {name!r} is {ft!r}, expected "
                            "{\"dtype\": ..., \"shape\": [positive integers], \"names\": ...}")


def read_episodes_table(root: Path) -> pa.Table | None:
    """Every row of meta/episodes (committed or not: info.json's total_episodes decides)."""
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        return None
    return pa.concat_tables([read_parquet(f, "dataset file") for f in files])


def is_empty_dataset_dir(root: str | os.PathLike) -> bool:
    """True when `root` holds no episode and nothing else: missing, empty, or only what a
    first append killed before its commit leaves (data/ and meta/ without info.json)."""
    root = Path(root)
    if not root.exists():
        return True
    return root.is_dir() and not (root / INFO_PATH).exists() and \
        all(p.name in ("data", "meta") and p.is_dir() for p in root.iterdir())

