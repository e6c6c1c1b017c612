"""The scripts under tools/ that read records run on the committed ones."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_study_rounds_prints_each_methods_rounds_from_the_tbox_records():
    p = subprocess.run([sys.executable, "tools/study_rounds.py", "results/tbox_1epoch/evals"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "| Flow 20 | trials |" in p.stdout and "round 1 (10000–10009)" in p.stdout
    assert "rounds 1–3" in p.stdout
