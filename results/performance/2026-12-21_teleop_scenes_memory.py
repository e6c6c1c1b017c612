"""Resident memory at the start of each scene of a recorded teleop session: 8 scenes of one
short episode each, synthetic gamepad and buttons, headless (session 18).

    cd <a tree> && python <this file>
"""
import os, sys, tempfile
ROOT = os.getcwd(); sys.path.insert(0, ROOT); sys.path.insert(0, os.path.join(ROOT, "tests"))
from test_teleop_record import ScriptedPresses, gamepad
from diagrams.sim import run_sim
def rss(): return int(open("/proc/self/statm").read().split()[1]) * 4096 / 1e6
marks = []
script = []
for k in range(8):
    script += [(1, lambda: marks.append(round(rss()))), (1, "start"), (10, "end")]
out = tempfile.mkdtemp() + "/reach"
f = run_sim(task="reach", mode="teleop", record=out, device="gamepad", meshcat=None, live=False,
            duration=3.0, seed=0, readers={"device": gamepad, "episode": ScriptedPresses(script)})
print(os.path.basename(ROOT), "saved", f["episodes_saved"], "RSS MB at each scene:", marks)
