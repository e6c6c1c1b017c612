"""Demonstration datasets in the LeRobotDataset v3 layout, read and written with pyarrow only
(LeRobot 0.4 opens them; docs/policies.md §Dataset layout). Split as LeRobot's own
`datasets/`: metadata.py (the layout, info.json), writer.py (appends and their commit
order), reader.py (episodes back as arrays), stats.py (per-episode and pooled stats).

    w = DatasetWriter(root, task_name="reach", tag_ids=[0]); w.add_episode(frames, ...)
    ds = DatasetReader(root); ds.num_episodes, ds.num_frames, ds.episode(0)
"""
from policies.dataset.metadata import INFO_PATH, is_empty_dataset_dir, policy_features
from policies.dataset.reader import DatasetReader
from policies.dataset.writer import DatasetWriter

__all__ = ["DatasetReader", "DatasetWriter", "INFO_PATH", "is_empty_dataset_dir",
           "policy_features"]
