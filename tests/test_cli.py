"""run.py: bad input gives one clear error line and exit code 2; the replay file is written."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(*args):
    return subprocess.run([sys.executable, "run.py", *args], cwd=ROOT, capture_output=True, text=True)


def assert_clean_error(p, *words):
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    lines = [l for l in p.stderr.splitlines() if l.startswith("error:")]
    assert len(lines) == 1, p.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.mark.parametrize("args,words", [
    (["collect", "--episodes", "x"], ["--episodes", "invalid int value", "'x'"]),
    (["bench", "foo"], ["what", "invalid choice", "'foo'"]),
])
def test_argparse_errors_are_one_error_line(args, words):
    p = run(*args)
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_unknown_task():
    assert_clean_error(run("sim", "--task", "kitchen", "--no-meshcat"), "kitchen", "reach")


@pytest.mark.parametrize("text,words", [
    ("task: reach\nsimulation_duration: abc\n", ["simulation_duration", "float"]),
    ("task: reach\nsimulaton_duration: 3\n", ["simulaton_duration", "unknown"]),
    ("task: [reach\n", ["line"]),
    ("task: reach\nrobot: {initial_posture: {knee: 0.3}}\n", ["knee"]),
])
def test_malformed_or_mistyped_scenario(tmp_path, text, words):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    assert_clean_error(run("sim", "--task", "reach", "--scenario", str(f), "--no-meshcat"),
                       str(f), *words)


def test_missing_mesh_names_the_file(tmp_path):
    (tmp_path / "m.sdf").write_text(
        '<?xml version="1.0"?><sdf version="1.9"><model name="m"><link name="l"><visual name="v">'
        "<geometry><mesh><uri>nothere.obj</uri></mesh></geometry></visual></link></model></sdf>")
    f = tmp_path / "s.yaml"
    f.write_text("task: reach\ndirectives:\n- add_model:\n    name: m\n"
                 f"    file: file://{tmp_path}/m.sdf\n")
    assert_clean_error(run("sim", "--task", "reach", "--scenario", str(f), "--no-meshcat"),
                       "nothere.obj")


def test_record_html_writes_a_self_contained_replay(tmp_path):
    out = tmp_path / "replay.html"
    p = run("sim", "--task", "reach", "--duration", "0.3", "--no-meshcat", "--record-html", str(out), "--json")
    assert p.returncode == 0, p.stderr
    html = out.read_text()
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:2000].lower()
    assert "animation" in html.lower() or "set_animation" in html
    assert "http://" not in html.split("<script")[0]  # no remote page needed to open it
