"""Reading a dataset written by policies/dataset/writer.py, episode by episode."""
from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa

from common.errors import UserError
from common.io import file_sha256, read_json_object, read_parquet
from policies.dataset.metadata import STATS_PATH, read_episodes_table, read_info
from policies.dataset.stats import aggregate_stats, per_episode_stats
from policies.dataset.video import lerobot_stats


def _column_to_numpy(col: pa.ChunkedArray | pa.Array, shape: Sequence[int]) -> np.ndarray:
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if pa.types.is_fixed_size_list(arr.type):
        return arr.flatten().to_numpy(zero_copy_only=False).reshape(len(arr), *shape)
    if pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type):
        return np.asarray(arr.to_pylist()).reshape(len(arr), *shape)
    return arr.to_numpy(zero_copy_only=False)


class DatasetReader:
    """Read access to a dataset written by DatasetWriter (or any v3 dataset with our keys),
    one episode at a time.

    ds = DatasetReader(root); ds.num_episodes, ds.num_frames, ds.tag_ids, ds.task_name,
    ds.fps, ds.features, ds.stats (of the committed frames), ds.info;
    ds.episode(i) → {column: np.ndarray (T, ...)} (one-number features as (T,));
    ds.episode_meta(i) → {length, scenario_yaml, seed, …};
    ds.video_keys (the video features, e.g. `observation.images.head`), ds.video_file(i, key)
    → the episode's mp4 (decoding is LeRobot's or policies/dataset/video.decode's job).

    Not LeRobot's `LeRobotDataset`, whose items are frames: this class has no len() or
    item access, so that neither count can be taken for the other.
    """

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        if not self.root.is_dir():
            raise UserError(f"dataset '{self.root}': no such directory")
        self.info = read_info(self.root)
        self.features: dict[str, dict] = self.info["features"]
        table = read_episodes_table(self.root)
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
        if not self.stats or any(st.get("count") != [self.num_frames]
                                 for st in self.stats.values()):
            # a crash between the stats.json and info.json renames: the committed rows decide
            per_ep = per_episode_stats(committed)
            if per_ep and per_ep[0]:
                self.stats = lerobot_stats(aggregate_stats(per_ep), self.features)

    task_name = property(lambda self: self.info["task_name"])
    tag_ids = property(lambda self: [int(t) for t in self.info["tag_ids"]])
    fps = property(lambda self: int(self.info["fps"]))
    num_episodes = property(lambda self: len(self._episodes))
    num_frames = property(lambda self: sum(e["length"] for e in self._episodes))
    video_keys = property(lambda self: [n for n, ft in self.features.items()
                                        if ft.get("dtype") == "video"])

    def video_file(self, i: int, key: str) -> Path:
        """The mp4 of episode i's video feature `key` (its frames from the episode's
        videos/<key>/from_timestamp on, one per dataset frame)."""
        if key not in self.video_keys:
            raise UserError(f"'{key}' is not a video feature of dataset '{self.root}' (its video "
                            f"features: {self.video_keys or 'none'})")
        meta = self.episode_meta(i)
        return self.root / self.info["video_path"].format(
            video_key=key, chunk_index=meta[f"videos/{key}/chunk_index"],
            file_index=meta[f"videos/{key}/file_index"])

    def episode_meta(self, i: int) -> dict:
        if not 0 <= i < self.num_episodes:
            raise UserError(f"episode {i}: the dataset '{self.root}' has episodes "
                            f"0..{self.num_episodes - 1}")
        return dict(self._episodes[i])

    def episode(self, i: int, *, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        meta = self.episode_meta(i)
        videos = self.video_keys
        names = [c for c in self.features if c not in videos] if columns is None else list(columns)
        unknown = [c for c in names if c not in self.features]
        if unknown:
            raise UserError(f"column(s) {unknown} not in dataset '{self.root}'")
        if set(names) & set(videos):
            raise UserError(f"column(s) {sorted(set(names) & set(videos))} of dataset "
                            f"'{self.root}' are videos, not data columns: read them from "
                            "video_file(i, key)")
        path = self.root / self.info["data_path"].format(
            chunk_index=meta["data/chunk_index"], file_index=meta["data/file_index"])
        table = read_parquet(path, "dataset file", columns=sorted(set(names) | {"episode_index"}))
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

    def verify(self) -> None:
        """UserError naming the first episode whose data file is missing, holds another
        number of rows than its metadata, or (where the metadata keeps one) differs from
        its sha256: a damaged dataset, refused before anything is appended or trained."""
        for i, meta in enumerate(self._episodes):
            rel = self.info["data_path"].format(chunk_index=meta["data/chunk_index"],
                                                file_index=meta["data/file_index"])
            path = self.root / rel
            fix = ("restore the file, or move the dataset aside and record it again "
                   "(collect records only what a dataset lacks)")
            if not path.is_file():
                raise UserError(f"dataset '{self.root}': episode {i}'s data file {rel} is "
                                f"missing; {fix}")
            digest = meta.get("data/sha256")
            if digest and file_sha256(path) != digest:
                raise UserError(f"dataset '{self.root}': episode {i}'s data file {rel} has "
                                f"changed since it was recorded (sha256 differs); {fix}")
            rows = int(np.sum(read_parquet(path, "dataset file", columns=["episode_index"])
                              ["episode_index"].to_numpy() == i))
            if rows != meta["length"]:
                raise UserError(f"dataset '{self.root}': episode {i} has {rows} rows in "
                                f"{rel}, its metadata says {meta['length']}; {fix}")

    def __repr__(self) -> str:
        return (f"DatasetReader('{self.root}', task={self.task_name!r}, tags={self.tag_ids}, "
                f"episodes={self.num_episodes}, frames={self.num_frames})")
