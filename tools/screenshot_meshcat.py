#!/usr/bin/env python3
"""A headless-Chromium screenshot of a live `run.py sim` Meshcat page, taken mid-run.

    python tools/screenshot_meshcat.py --out docs/reach_live.png --at 9 -- \\
        --task reach --mode auto --seed 500 --duration 14

Starts `run.py sim <args>`, opens its Meshcat URL in Debian's Chromium (`apt install
chromium`) through Playwright (`pip install -e .[screenshot]`; Playwright drives the
system's Chromium, it downloads no browser), follows the run's progress bar, and when the
run is `--at` simulated seconds in, freezes it (SIGSTOP) and writes the page. Then it ends
the run.

Why Playwright rather than `chromium --screenshot`: Meshcat animates every frame, so
`--virtual-time-budget` renders hundreds of software-GL frames before it shoots, which on a
loaded 2-core machine did not finish in minutes; a page opened once and shot when wanted
costs one frame.
"""
from __future__ import annotations

import argparse
import fcntl
import os
import pty
import re
import shutil
import signal
import struct
import subprocess
import sys
import termios
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from apps.simulator_tools import PROGRESS_STEP  # noqa: E402  (the progress bar's step)
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
                 "--disable-background-networking", "--disable-component-update", "--hide-scrollbars"]


class _Run:
    """`run.py sim` with its stderr on a pseudo-terminal, so that its progress bar (tqdm
    draws one only on a terminal) tells how far the simulation is."""

    def __init__(self, args):
        master, slave = pty.openpty()
        # a new terminal is 0 columns wide, and tqdm draws nothing on it
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 160, 0, 0))
        self.proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "run.py"), "sim", *args],
                                     stderr=slave, cwd=ROOT)
        os.close(slave)
        self._fd, self._buf = master, ""

    def _read(self) -> bool:
        """Reads what the run printed; False once it is over."""
        try:
            chunk = os.read(self._fd, 4096).decode(errors="replace")
        except OSError:  # the run closed its terminal
            return False
        if not chunk:
            return False
        sys.stderr.write(chunk)
        self._buf = (self._buf + chunk)[-8192:]
        return True

    def wait_for(self, pattern: str):
        """The first match of `pattern` in what the run prints, or None if it ends first."""
        while True:
            m = re.search(pattern, self._buf)
            if m:
                return m
            if not self._read():
                return None

    def wait_until(self, sim_s: float) -> bool:
        """Blocks until the progress bar (it counts simulated seconds) reaches `sim_s`."""
        while True:
            done = re.findall(r"([\d.]+)/([\d.]+) sim s \[", self._buf)
            if done and float(done[-1][0]) >= sim_s - PROGRESS_STEP / 2:
                return True
            if not self._read():
                return False


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--at", type=float, default=8.0, help="simulated seconds into the run (default 8)")
    p.add_argument("--settle", type=float, default=3.0,
                   help="wall seconds for the page to draw the last state it was sent (default 3)")
    p.add_argument("--size", default="1280x800", help="the page's size, WxH")
    p.add_argument("--controls", action="store_true",
                   help="open the page's controls panel (buttons and read-outs) before the shot")
    p.add_argument("sim_args", nargs=argparse.REMAINDER, help="-- then the arguments of run.py sim")
    a = p.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("error: no chromium on PATH (apt install chromium)", file=sys.stderr)
        return 2
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        print("error: Playwright is not installed: pip install -e '.[screenshot]'", file=sys.stderr)
        return 2
    width, height = (int(v) for v in a.size.split("x"))
    run = _Run([x for x in a.sim_args if x != "--"])
    try:
        url = run.wait_for(r"Meshcat: (http://\S+)")
        if url is None:
            print("error: the run printed no Meshcat URL", file=sys.stderr)
            return 1
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(url.group(1))
            if a.controls:
                page.get_by_text("Open Controls").click(timeout=60_000)
            if not run.wait_until(a.at):
                print(f"error: the run ended before {a.at} simulated s", file=sys.stderr)
                return 1
            # Freeze the run (its Meshcat server too): the page keeps the scene it was sent.
            run.proc.send_signal(signal.SIGSTOP)
            time.sleep(a.settle)
            out = os.path.abspath(a.out)
            page.screenshot(path=out, timeout=180_000)  # software GL on a loaded machine is slow
            browser.close()
        print(f"\nwrote {out} from {url.group(1)} at {a.at} simulated s", file=sys.stderr)
        return 0
    finally:
        run.proc.send_signal(signal.SIGCONT)
        run.proc.terminate()
        run.proc.wait(timeout=30)


if __name__ == "__main__":
    sys.exit(main())
