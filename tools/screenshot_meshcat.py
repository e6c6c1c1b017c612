#!/usr/bin/env python3
"""A headless-Chromium screenshot of a live `run.py sim` Meshcat page.

    python tools/screenshot_meshcat.py --out docs/reach_live.png -- \\
        --task reach --mode auto --seed 500 --duration 14

Starts `run.py sim <args>`, reads the Meshcat URL it prints, waits until the run is over
(or `--after` wall seconds) and lets Debian's Chromium (apt install chromium) render the page, then stops the run.

Measured here (2 slow cores, 2026-12-15): the page of a finished 2 s stand run rendered in
~9 s with the whole scene. Mid-run, and on the page of a finished 14 s policy run (whose
recorded animation plays), Chromium's virtual-time budget did not finish within 180 s while
other jobs kept both cores busy; a plain --timeout caught the page before Talos's meshes had
arrived. Not yet a dependable shot of a policy run.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader",
                  "--hide-scrollbars", "--window-size=1280,800", "--virtual-time-budget=8000"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--after", type=float, default=None,
                   help="wall seconds after the URL appears (default: once the run is over, "
                        "its page showing the last state)")
    p.add_argument("sim_args", nargs=argparse.REMAINDER, help="-- then the arguments of run.py sim")
    a = p.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("error: no chromium on PATH (apt install chromium)", file=sys.stderr)
        return 2
    args = [x for x in a.sim_args if x != "--"]
    sim = subprocess.Popen([sys.executable, os.path.join(ROOT, "run.py"), "sim", *args],
                           stderr=subprocess.PIPE, text=True, cwd=ROOT)
    url = None
    try:
        for line in sim.stderr:
            sys.stderr.write(line)
            m = re.search(r"Meshcat: (http://\S+)", line)
            if m:
                url = m.group(1)
                break
        if url is None:
            print("error: the run printed no Meshcat URL", file=sys.stderr)
            return 1
        if a.after is None:
            for line in sim.stderr:
                sys.stderr.write(line)
                if "the run is over" in line:
                    break
        # keep draining the run's stderr so it never blocks on a full pipe
        threading.Thread(target=lambda: [sys.stderr.write(x) for x in sim.stderr], daemon=True).start()
        time.sleep(a.after or 1.0)
        out = os.path.abspath(a.out)
        subprocess.run([chromium, *CHROMIUM_FLAGS, f"--screenshot={out}", url], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=180)
        print(f"wrote {out} from {url}", file=sys.stderr)
        return 0
    finally:
        sim.terminate()
        sim.wait(timeout=30)


if __name__ == "__main__":
    sys.exit(main())
