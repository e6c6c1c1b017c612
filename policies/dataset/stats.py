"""Per-episode statistics (the stats/<feature>/<k> columns of meta/episodes) and their
exact pooling into meta/stats.json: mean, std, min, max and count of every numeric feature,
as LeRobot computes them."""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pyarrow as pa


def episode_stats(columns: Mapping[str, np.ndarray]) -> dict[str, dict[str, list]]:
    """min, max, mean, std and count of every numeric column of one episode."""
    stats = {}
    for name, a in columns.items():
        if a.dtype.kind not in "fiub":
            continue
        x = a.reshape(a.shape[0], -1).astype(np.float64)
        stats[name] = {"min": x.min(0).tolist(), "max": x.max(0).tolist(),
                       "mean": x.mean(0).tolist(), "std": x.std(0).tolist(),
                       "count": [int(x.shape[0])]}
    return stats


def aggregate_stats(per_episode: list[dict[str, dict[str, list]]]) -> dict:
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


def per_episode_stats(table: pa.Table) -> list[dict[str, dict[str, list]]]:
    """The stats/<feature>/<k> columns of meta/episodes, one dict per row."""
    per_ep = [{} for _ in range(table.num_rows)]
    for c in table.column_names:
        if c.startswith("stats/"):
            _, name, k = c.split("/")
            for i, v in enumerate(table[c].to_pylist()):
                per_ep[i].setdefault(name, {})[k] = v
    return per_ep

