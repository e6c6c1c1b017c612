"""run.py: bad input gives one clear error line and exit code 2; the replay file is written."""
import base64
import os
import re
import subprocess
import sys
from html.parser import HTMLParser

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
    (["eval", "--task", "reach", "--policy", "models/policies/reach_flow", "--trials", "1",
      "--latency-ms", "-5"], ["--latency-ms", "milliseconds ≥ 0", "-5"]),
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


@pytest.mark.slow
def test_record_html_writes_a_self_contained_replay(tmp_path):
    out = tmp_path / "replay.html"
    p = run("sim", "--task", "reach", "--duration", "0.3", "--no-meshcat", "--record-html", str(out), "--json")
    assert p.returncode == 0, p.stderr
    html = out.read_text()
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:2000].lower()
    assert "animation" in html.lower() or "set_animation" in html
    _assert_self_contained(html)


# The only absolute URLs Drake's bundled MeshCat viewer may carry: XML namespaces, and links
# that nothing fetches when the file is opened (a link shown when WebXR is unavailable, a
# console hint, a comment, the VR-controller models fetched only inside a VR session, and the
# default server address of the viewer's connect(), which a static page never calls).
_NAMESPACE = re.compile(r"^https?://www\.w3\.org/")
_ANCHOR = 'A.href="https://immersiveweb.dev/"'
_VIEWER_LINKS = {
    "https://immersiveweb.dev/",
    "https://developer.mozilla.org/en-US/docs/Web/Security/Secure_Contexts",
    "https://beej.us/blog/data/javascript-gamepad/",
    "https://cdn.jsdelivr.net/npm/@webxr-input-profiles/assets@1.0/dist/profiles",
    "ws://${location.host}",
}
# A reference that a browser loads: src=/href= and CSS url() / @import, ES imports, fetch, to an
# absolute (scheme://) or protocol-relative (//host) address.
_LOADS = [
    re.compile(r"""\b(?:src|href)\s*=\s*["'`]?\s*(?:[a-z][a-z0-9+.-]*:)?//""", re.I),
    re.compile(r"""url\(\s*["']?\s*(?:[a-z][a-z0-9+.-]*:)?//""", re.I),
    re.compile(r"""@import\s+(?:url\()?\s*["']?\s*(?:[a-z][a-z0-9+.-]*:)?//""", re.I),
    re.compile(r"""\bimport\s*(?:\(|[\w{}*,\s]+\bfrom\s*)\s*["'`]\s*(?:[a-z][a-z0-9+.-]*:)?//"""),
    re.compile(r"""\bfetch\(\s*["'`]\s*(?:[a-z][a-z0-9+.-]*:)?//"""),
]


def _assert_self_contained(html: str):
    """Nothing outside the file is needed to open it and play the recording."""
    # The markup (script bodies are not markup): no element loads anything from elsewhere.
    refs = []

    class Tags(HTMLParser):
        def handle_starttag(self, tag, attrs):
            refs.extend((tag, k, v) for k, v in attrs if k in ("src", "href", "data", "poster") and v)
            if tag == "link":
                refs.append((tag, "link", dict(attrs).get("href")))

    Tags().feed(html)
    assert [r for r in refs if not str(r[2]).startswith("data:")] == []
    # Whole file: every absolute URL is a namespace or one of the viewer's own inert links...
    urls = set(re.findall(r"""(?:https?|wss?|file)://[^\s"'`<>()\\]*""", html))
    assert {u for u in urls if not _NAMESPACE.match(u)} <= _VIEWER_LINKS, urls
    assert "localhost" not in html.replace("support localhost and allowlists", "")
    assert "viewer.connect(" not in html and html.count("new WebSocket(") <= 1  # no live server
    # ...and none sits where a browser would load it (the VR profiles are a JS string field).
    # (The WebXR hint is an <a> the viewer builds: a link to click, loaded by nobody.)
    for pattern in _LOADS:
        loads = [html[m.start() - 2:m.end() + 40] for m in pattern.finditer(html)]
        assert [x for x in loads if _ANCHOR not in x] == [], pattern.pattern
    assert html.count(_ANCHOR) == html.count('createElement("a");return!1===window.isSecureContext')
    # The recording itself is inlined: data: URIs whose decoded commands point nowhere else.
    payloads = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)
    assert len(payloads) > 10
    decoded = b"".join(base64.b64decode(p) for p in payloads)
    assert b"set_animation" in decoded
    assert b"map_Kd tag36h11_0.png" in decoded and b"data:image/png;base64," in decoded  # the tag texture
    for scheme in (b"http://", b"https://", b"file://", b"localhost"):
        assert scheme not in decoded, scheme


@pytest.mark.slow
def test_a_live_run_keeps_its_page_up_with_the_replay_until_ctrl_c():
    """The first run a person tries: the page is there after the run, until Ctrl-C."""
    import signal
    import time
    import urllib.request

    def as_from_a_shell():  # a person's Ctrl-C: SIGINT handled, whatever the test process inherited
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})

    p = subprocess.Popen([sys.executable, "run.py", "sim", "--task", "reach", "--duration", "0.3"],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=as_from_a_shell)
    try:
        url = None
        for line in p.stderr:
            m = re.search(r"replay it at (http://\S+) ", line)
            if m:
                url = m.group(1)
                break
        assert url, "the run says where its replay is"
        time.sleep(1.0)
        assert p.poll() is None, "the process stays up after the run"
        with urllib.request.urlopen(url, timeout=10) as page:
            assert page.status == 200 and b"meshcat" in page.read().lower()
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=30)
        assert p.returncode == 0 and "fell: False" in out
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.slow
def test_exit_ends_a_live_run_at_its_end():
    p = subprocess.run([sys.executable, "run.py", "sim", "--task", "reach", "--duration", "0.3", "--exit",
                        "--json"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "Meshcat: http://localhost" in p.stderr and "replay it at" not in p.stderr
