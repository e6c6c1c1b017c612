"""The head camera's video in the dataset (`collect --record-camera`, policies/dataset/video.py).

Two short reach episodes recorded through the CLI with the real loop (rendered camera,
detector, SEIKO); the video is decoded with PyAV (no LeRobot) and compared with frames the
station's own head camera renders from the recorded plant positions, so the recorder, the
frame holding and the encoding are checked against an independent render. Writer-level
cases (mixing, crashes, bad input) use synthetic episodes and small images.
"""
import json
import os
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from common.errors import UserError
from policies.dataset import DatasetReader, DatasetWriter
from policies.dataset import video
from policies.synthetic import reach_episode

av = pytest.importorskip("av")   # the `video` extra

ROOT = os.path.join(os.path.dirname(__file__), "..")
KEY = "observation.images.head"
DURATION = 0.5   # s per episode: 51 frames, 16 camera frames
SEED = 3


def _run(*args):
    return subprocess.run([sys.executable, "run.py", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("video") / "D"
    r = _run("collect", "--task", "reach", "--episodes", 2, "--seed", SEED, "--out", out,
             "--record-camera", "--duration", DURATION, "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    return out, json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow   # the collected episodes
def test_info_declares_the_video_feature_in_lerobot_v3_layout(dataset):
    out, figures = dataset
    assert figures["episodes"] == 2
    info = json.loads((out / "meta/info.json").read_text())
    ft = info["features"][KEY]
    assert (ft["dtype"], ft["shape"], ft["names"]) == ("video", [480, 640, 3], ["height", "width", "channels"])
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    files = sorted(p.relative_to(out).as_posix() for p in (out / "videos").rglob("*") if p.is_file())
    assert files == [f"videos/{KEY}/chunk-000/file-000.mp4", f"videos/{KEY}/chunk-000/file-001.mp4"]
    # the info block is what LeRobot's get_video_info reads from the file
    with av.open(str(out / files[0])) as c:
        s = c.streams.video[0]
        probed = {"video.height": s.height, "video.width": s.width, "video.codec": s.codec.canonical_name,
                  "video.pix_fmt": s.pix_fmt, "video.fps": int(s.base_rate)}
        assert not c.streams.audio
    assert {k: ft["info"][k] for k in probed} == probed and probed["video.fps"] == info["fps"] == 100
    assert ft["info"]["video.channels"] == 3 and ft["info"]["has_audio"] is False
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for i, ep in enumerate(episodes):
        assert (ep[f"videos/{KEY}/chunk_index"], ep[f"videos/{KEY}/file_index"]) == (0, i)
        assert ep[f"videos/{KEY}/from_timestamp"] == 0.0
        assert ep[f"videos/{KEY}/to_timestamp"] == pytest.approx(ep["length"] / 100)
    assert KEY not in pq.read_table(out / "data/chunk-000/file-000.parquet").column_names
    stats = json.loads((out / "meta/stats.json").read_text())[KEY]
    assert np.shape(stats["mean"]) == (3, 1, 1) and 0 < np.min(stats["mean"]) < np.max(stats["max"]) <= 1
    assert stats["count"] == [sum(ep["length"] for ep in episodes)]
    ds = DatasetReader(out)
    assert ds.video_keys == [KEY] and ds.video_file(1, KEY) == out / files[1]
    assert KEY not in ds.episode(0)          # the data columns only
    with pytest.raises(UserError, match="are videos, not data columns"):
        ds.episode(0, columns=[KEY])


def _render_full_frames(out, ds, episode, rows):
    """The station's head camera, whole frame, at the plant positions recorded at `rows`."""
    from pydrake.common.yaml import yaml_load_typed

    from diagrams.scenario import Scenario
    from diagrams.station import MakeStation, station_plant

    meta = ds.episode_meta(episode)
    scenario = yaml_load_typed(schema=Scenario, data=meta["scenario_yaml"])
    station = MakeStation(scenario, seed=int(meta["seed"]))
    context = station.CreateDefaultContext()
    plant = station_plant(station)
    plant_context = plant.GetMyMutableContextFromRoot(context)
    q = ds.episode(episode, columns=["sim.plant_q"])["sim.plant_q"]
    images = []
    for r in rows:
        plant.SetPositions(plant_context, q[r])
        images.append(station.GetOutputPort("head_camera.rgb_image").Eval(context).data[:, :, :3].copy())
    return images


@pytest.mark.slow   # the collected episodes
def test_decoding_at_a_frame_timestamp_gives_the_latest_camera_image(dataset):
    out, _ = dataset
    ds = DatasetReader(out)
    ts = ds.episode(0, columns=["timestamp"])["timestamp"]
    times, frames = video.decode(ds.video_file(0, KEY))
    assert len(frames) == len(ts) and np.allclose(times, ts, atol=1e-6)   # one per dataset frame
    assert frames[0].shape == (480, 640, 3)
    camera = np.floor(ts * 30 + 1e-6).astype(int)     # the latest 30 Hz camera frame at each row
    for k in np.unique(camera):                         # held: identical until the next one
        rows = np.flatnonzero(camera == k)
        assert all(np.array_equal(frames[r], frames[rows[0]]) for r in rows), k
    assert len({frames[r].tobytes() for r in range(len(frames))}) > 1      # the view changes
    # rows 0 and 40 (t = 0, 0.4 s) are camera instants; rows +1..+3 still show that image
    starts = [0, 40]
    for start, rendered in zip(starts, _render_full_frames(out, ds, 0, starts)):
        for r in range(start, start + 4):
            diff = np.abs(frames[r].astype(int) - rendered.astype(int))
            assert diff.max() <= 3 and diff.mean() < 1.0, (r, diff.max(), diff.mean())


@pytest.mark.slow   # the collected episodes
def test_without_the_flag_the_recorded_data_is_the_same_and_nothing_else_is_written(dataset, tmp_path):
    from apps.collect import collect

    out, _ = dataset
    plain = tmp_path / "plain"
    collect(task="reach", episodes=1, out=str(plain), seed=SEED, duration=DURATION)
    assert not (plain / "videos").exists()
    info = json.loads((plain / "meta/info.json").read_text())
    assert info["video_path"] is None and all(f["dtype"] != "video" for f in info["features"].values())
    cols = pq.read_table(plain / "meta/episodes/chunk-000/file-000.parquet").column_names
    assert not [c for c in cols if KEY in c]
    # the camera recorder renders only: the episode's data is byte for byte the same
    assert (plain / "data/chunk-000/file-000.parquet").read_bytes() == \
        (out / "data/chunk-000/file-000.parquet").read_bytes()
    # a dataset with video and one without are never mixed, before anything runs
    with pytest.raises(UserError, match="append to it with --record-camera"):
        collect(task="reach", episodes=3, out=str(out), seed=SEED)
    with pytest.raises(UserError, match="append to it without --record-camera"):
        collect(task="reach", episodes=2, out=str(plain), seed=SEED, record_camera=True)


def test_record_camera_without_pyav_names_the_extra(tmp_path, monkeypatch):
    from apps.collect import collect

    monkeypatch.setitem(sys.modules, "av", None)      # as if the extra were not installed
    with pytest.raises(UserError, match=r"--record-camera needs PyAV.*\[video\]"):
        collect(task="reach", episodes=1, out=str(tmp_path / "D"), record_camera=True)
    assert not (tmp_path / "D").exists()


# -- the writer, with synthetic episodes ---------------------------------------------------
SIZE = (24, 32)


def _episode(rng):
    ep = reach_episode(rng, mode=1, wait_s=0.1, move_s=0.1, hold_s=0.1)
    T = len(ep["right_hand.tau"])
    times = np.arange(0, T / 100, 1 / 30)
    images = [rng.integers(0, 256, (*SIZE, 3), dtype=np.uint8) for _ in times]
    return ep, (times, images)


def _writer(root, videos=True):
    return DatasetWriter(root, task_name="reach", tag_ids=[0], videos={KEY: SIZE} if videos else None)


def test_writer_holds_each_image_until_the_next_and_refuses_mixing(tmp_path):
    rng = np.random.default_rng(0)
    ep, (times, images) = _episode(rng)
    _writer(tmp_path / "v").add_episode(ep, scenario_yaml="", seed=0, videos={KEY: (times, images)})
    ds = DatasetReader(tmp_path / "v")
    got_t, frames = video.decode(ds.video_file(0, KEY))
    assert np.allclose(got_t, np.arange(len(got_t)) / 100) and len(frames) == ds.num_frames
    for i, frame in enumerate(frames):
        k = int(np.searchsorted(times, i / 100 + 1e-9, side="right") - 1)
        assert np.abs(frame.astype(int) - images[k].astype(int)).max() <= 3, i
    _writer(tmp_path / "plain", videos=False).add_episode(ep, scenario_yaml="", seed=0)
    with pytest.raises(UserError, match=r"has video features \[\], this recording"):
        _writer(tmp_path / "plain")
    with pytest.raises(UserError, match="has video features"):
        _writer(tmp_path / "v", videos=False)


@pytest.mark.parametrize("change, match", [
    (lambda v: {}, "expected the declared video features"),
    (lambda v: {KEY: (v[0], [im[:, :-1] for im in v[1]])}, r"image 0 is uint8 of shape \(24, 31, 3\)"),
    (lambda v: {KEY: (v[0] + 0.05, v[1])}, "expected an image at or before every frame"),
    (lambda v: {KEY: (v[0][::-1], v[1])}, "increasing"),
    (lambda v: {KEY: v[1]}, r"expected \(times, images\)"),
    ("late", "a dataset with videos needs frame i at i / fps"),
])
def test_bad_video_input_is_refused_and_nothing_is_written(tmp_path, change, match):
    ep, videos = _episode(np.random.default_rng(1))
    w = _writer(tmp_path / "D")
    if change == "late":    # rows not at frame_index / fps: LeRobot would decode other frames
        ep["timestamp"] = np.arange(len(ep["right_hand.tau"])) / 100 + 0.01
    with pytest.raises(UserError, match=match):
        w.add_episode(ep, scenario_yaml="", seed=0, videos={KEY: videos} if change == "late" else change(videos))
    assert not (tmp_path / "D").exists() or not list((tmp_path / "D").rglob("*.mp4"))


def test_metadata_naming_videos_without_a_video_path_is_refused(tmp_path):
    ep, videos = _episode(np.random.default_rng(4))
    _writer(tmp_path / "D").add_episode(ep, scenario_yaml="", seed=0, videos={KEY: videos})
    info_path = tmp_path / "D/meta/info.json"
    info = json.loads(info_path.read_text())
    info_path.write_text(json.dumps(info | {"video_path": None}))
    with pytest.raises(UserError, match=r"video features \['observation.images.head'\] but 'video_path' is None"):
        DatasetReader(tmp_path / "D")


class Crash(Exception):
    pass


@pytest.mark.parametrize("k", [2, 3])   # the 2nd replacement is the mp4, the 3rd meta/episodes
def test_an_interrupted_append_leaves_no_referenced_half_written_video(tmp_path, monkeypatch, k):
    rng = np.random.default_rng(2)
    root = tmp_path / "D"
    (ep0, v0), (ep1, v1), (ep2, v2) = (_episode(rng) for _ in range(3))
    _writer(root).add_episode(ep0, scenario_yaml="", seed=0, videos={KEY: v0})
    calls, real_replace = [], os.replace

    def crash_on_kth(src, dst):
        calls.append(str(dst))
        if len(calls) == k:
            raise Crash(dst)
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", crash_on_kth)
    with pytest.raises(Crash):
        _writer(root).add_episode(ep1, scenario_yaml="", seed=1, videos={KEY: v1})
    monkeypatch.setattr(os, "replace", real_replace)
    assert calls[1].endswith(f"videos/{KEY}/chunk-000/file-001.mp4")
    assert not list(root.rglob("*.mp4*tmp*"))                    # no half-written video
    assert (root / f"videos/{KEY}/chunk-000/file-001.mp4").exists() == (k == 3)   # an orphan
    assert DatasetReader(root).num_episodes == 1                 # ...that no episode names
    _writer(root).add_episode(ep2, scenario_yaml="", seed=2, videos={KEY: v2})
    ds = DatasetReader(root)
    _, frames = video.decode(ds.video_file(1, KEY))
    assert ds.num_episodes == 2 and np.abs(frames[0].astype(int) - v2[1][0].astype(int)).max() <= 3


def test_the_recorder_keeps_its_frames_in_the_context():
    """Two contexts of one diagram (station + camera frame recorder), advanced in turn, each
    record their own frames: the second one's robot head is turned aside."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from apps.collect import CAMERA_RECORDER, AddCameraFrameRecorder
    from diagrams.loop_builder import holding_command
    from diagrams.scenario import load_scenario
    from diagrams.station import MakeStation, station_plant

    scenario = load_scenario(task="reach")
    builder = DiagramBuilder()
    station = builder.AddNamedSystem("station", MakeStation(scenario, seed=0))
    hold = builder.AddSystem(ConstantVectorSource(holding_command(station_plant(station), scenario)))
    builder.Connect(hold.get_output_port(), station.GetInputPort("robot.joint_position_command"))
    AddCameraFrameRecorder(builder, station=station, scenario=scenario)
    diagram = builder.Build()
    recorder = diagram.GetSubsystemByName(CAMERA_RECORDER)
    plant = station_plant(station)

    def simulator(turn):
        context = diagram.CreateDefaultContext()
        if turn:
            plant_context = plant.GetMyMutableContextFromRoot(context)
            q = plant.GetPositions(plant_context)
            q[0:4] = [np.cos(0.05), 0, 0, np.sin(0.05)]     # the base turned 0.1 rad about z
            plant.SetPositions(plant_context, q)
        return Simulator(diagram, context)

    def frames(sim):
        return recorder.frames(recorder.GetMyContextFromRoot(sim.get_context()))

    alone = simulator(False)
    alone.AdvanceTo(0.05)
    first, second = simulator(False), simulator(True)
    for t in (0.02, 0.05):
        first.AdvanceTo(t)
        second.AdvanceTo(t)
    (t1, im1), (t2, im2), (ta, ima) = frames(first), frames(second), frames(alone)
    assert np.allclose(t1, [0, 1 / 30]) and np.allclose(t2, t1) and np.allclose(ta, t1)
    assert all(np.array_equal(a, b) for a, b in zip(im1, ima))          # as if it ran alone
    assert not np.array_equal(im1[0], im2[0])                           # its own view
