"""Video features of a dataset: camera images stored as mp4 in LeRobot v3's `videos/` layout.

    videos/<key>/chunk-000/file-NNN.mp4     one file per episode (as data/), N = episode index

LeRobot decodes a video feature at each frame's `timestamp` (plus the episode's
`videos/<key>/from_timestamp`, 0 here), so a video runs at the dataset's fps with one video
frame per dataset frame: dataset frame i shows the camera image that was the latest at its
time (the image of the largest time ≤ timestamp[i]), held until the next image arrives.

Encoding (PyAV, the `video` extra): H.264 (libx264) at constant rate factor 0, which is
lossless in YUV, with 4:4:4 chroma, so a decoded pixel differs from the rendered one only by
the RGB ↔ YUV rounding (≤ 3 levels of 255); ffmpeg, torchcodec and PyAV (LeRobot's
decoders) read it (docs/architecture.md §Data). A keyframe every KEYFRAME_INTERVAL frames bounds what a random access decodes.
"""
from __future__ import annotations

import fractions
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from common.errors import UserError, optional_import

VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
CODEC = "libx264"
PIX_FMT = "yuv444p"
ENCODER_OPTIONS = {"crf": "0", "preset": "ultrafast"}
KEYFRAME_INTERVAL = 10   # frames: 0.1 s at 100 fps
# s: an image counts as taken at a frame's time within this (float times of two clocks)
TIME_TOLERANCE = 1e-6


def require_av(what: str):
    """PyAV, or a UserError naming the optional extra that installs it."""
    return optional_import("av", f"{what} needs PyAV to encode the video: pip install "
                                 "'talos-multisupport[video]' (the `video` extra)")


def video_feature(height: int, width: int, info: dict | None = None) -> dict:
    """info.json's entry of an RGB video feature, as LeRobot writes it."""
    return {"dtype": "video", "shape": [int(height), int(width), 3],
            "names": ["height", "width", "channels"], "info": info}


def stream_info(height: int, width: int, fps: int) -> dict:
    """The `info` block LeRobot v3 writes for a video feature (its get_video_info keys)."""
    return {"video.height": int(height), "video.width": int(width), "video.codec": "h264",
            "video.pix_fmt": PIX_FMT, "video.is_depth_map": False, "video.fps": int(fps),
            "video.channels": 3, "has_audio": False}


def hold_indices(image_times: np.ndarray, frame_times: np.ndarray, *, key: str) -> np.ndarray:
    """For each dataset frame, the index of the latest image taken at or before its time."""
    image_times = np.asarray(image_times, float)
    frame_times = np.asarray(frame_times, float)
    if image_times.ndim != 1 or len(image_times) == 0:
        raise UserError(f"video '{key}': expected at least one image with its time")
    if np.any(np.diff(image_times) <= 0) or not np.all(np.isfinite(image_times)):
        raise UserError(f"video '{key}': image times must be finite and increasing")
    idx = np.searchsorted(image_times, frame_times + TIME_TOLERANCE, side="right") - 1
    if idx[0] < 0:
        raise UserError(f"video '{key}': the first image is at {image_times[0]:.4f} s, after the "
                        f"first frame at {frame_times[0]:.4f} s; expected an image at or before "
                        "every frame")
    return idx


def check_images(images: Sequence[np.ndarray], shape: Sequence[int], *, key: str) -> None:
    for k, im in enumerate(images):
        if np.shape(im) != tuple(shape) or np.asarray(im).dtype != np.uint8:
            raise UserError(f"video '{key}': image {k} is {np.asarray(im).dtype} of shape "
                            f"{np.shape(im)}, expected uint8 of shape {tuple(shape)} (RGB)")


def encode(path: Path, images: Sequence[np.ndarray], idx: np.ndarray, fps: int) -> None:
    """Writes `images[idx[i]]` as video frame i at time i / fps to `path` (atomically: a
    temporary name, renamed when the file is complete)."""
    av = require_av("a video feature")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}")
    h, w = np.shape(images[0])[:2]
    try:
        with av.open(str(tmp), "w", format="mp4") as container:
            stream = container.add_stream(CODEC, rate=int(fps))
            stream.width, stream.height, stream.pix_fmt = w, h, PIX_FMT
            stream.options = dict(ENCODER_OPTIONS, g=str(KEYFRAME_INTERVAL))
            for i, k in enumerate(idx):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(images[k]), format="rgb24")
                frame.pts, frame.time_base = i, fractions.Fraction(1, int(fps))
                container.mux(stream.encode(frame))
            container.mux(stream.encode())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def image_stats(images: Sequence[np.ndarray], idx: np.ndarray) -> dict[str, list]:
    """Per-channel min, max, mean, std of the video's frames in [0, 1] (LeRobot's image
    stats), over every dataset frame (a held image counts once per frame it is shown in)."""
    used, counts = np.unique(idx, return_counts=True)
    n = np.asarray(counts, float)
    sums, squares, lo, hi = [], [], [], []
    for k in used:
        x = np.asarray(images[k], np.float64).reshape(-1, 3) / 255.0
        sums.append(x.mean(0))
        squares.append((x ** 2).mean(0))
        lo.append(x.min(0))
        hi.append(x.max(0))
    mean = (n[:, None] * np.array(sums)).sum(0) / n.sum()
    var = (n[:, None] * np.array(squares)).sum(0) / n.sum() - mean ** 2
    return {"min": np.min(lo, 0).tolist(), "max": np.max(hi, 0).tolist(), "mean": mean.tolist(),
            "std": np.sqrt(np.maximum(var, 0)).tolist(), "count": [int(len(idx))]}


def lerobot_stats(stats: dict, features: dict) -> dict:
    """stats.json as LeRobot reads it: a video feature's per-channel stats of shape (3, 1, 1)."""
    out = dict(stats)
    for name, ft in features.items():
        if ft["dtype"] == "video" and name in out:
            out[name] = {k: v if k == "count" else [[[x]] for x in np.ravel(v).tolist()]
                         for k, v in out[name].items()}
    return out


def decode(path: str | os.PathLike) -> tuple[np.ndarray, list]:
    """(times (N,) s, RGB uint8 frames) of a video file, every frame (for checks and tools)."""
    av = require_av("decoding a video")
    times, frames = [], []
    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            times.append(float(frame.time))
            frames.append(frame.to_ndarray(format="rgb24"))
    return np.asarray(times), frames
