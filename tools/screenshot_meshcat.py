#!/usr/bin/env python3
"""A headless-Chromium screenshot of a live `run.py sim` Meshcat page, taken mid-run.

    python tools/screenshot_meshcat.py --out docs/reach_live.png --after 12 -- \\
        --task reach --mode auto --seed 3 --duration 20

Starts `run.py sim <args> --exit`, reads the Meshcat URL it prints, waits `--after` wall
seconds and lets Debian's Chromium (apt install chromium) render the page, then stops the run.

Measured here (2 slow cores): on a finished run's page the shot takes ~9 s and shows the
whole scene; mid-run, while the simulation keeps both cores busy, Chromium's virtual-time
budget did not finish within 180 s, and a plain --timeout caught the page before Talos's
meshes had arrived. Shoot a finished run (`--after` longer than the run) until that is solved.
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
    p.add_argument("--after", type=float, default=10.0, help="wall seconds after the URL appears")
    p.add_argument("sim_args", nargs=argparse.REMAINDER, help="-- then the arguments of run.py sim")
    a = p.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("error: no chromium on PATH (apt install chromium)", file=sys.stderr)
        return 2
    args = [x for x in a.sim_args if x != "--"]
    sim = subprocess.Popen([sys.executable, os.path.join(ROOT, "run.py"), "sim", *args, "--exit"],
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
        # keep draining the run's stderr so it never blocks on a full pipe
        threading.Thread(target=lambda: [sys.stderr.write(x) for x in sim.stderr], daemon=True).start()
        time.sleep(a.after)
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
