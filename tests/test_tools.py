"""The scripts under tools/ that read records run on the committed ones."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_study_rounds_prints_each_methods_rounds_from_the_tbox_records():
    p = subprocess.run([sys.executable, "tools/study_rounds.py", "results/tbox_1epoch/evals"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "| Flow 20 steps (in) | trials |" in p.stdout and "round 1 (10000–10009)" in p.stdout
    assert "rounds 1–3" in p.stdout
    # the one-epoch records predate the paper's final reading: its column says so
    assert "| 16 / 30 = 0.53 [0.36, 0.70] | – |" in p.stdout


def test_study_rounds_gives_both_readings_of_the_ubox_records_and_names_a_missing_folder():
    p = subprocess.run([sys.executable, "tools/study_rounds.py", "--study", "ubox"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "| Shared autonomy (in) | trials |" in p.stdout
    assert "| rounds 1–3 | 30 | 10 / 30 = 0.33 [0.19, 0.51] | 3 / 30 = 0.10 [0.03, 0.26] |" in p.stdout
    bad = subprocess.run([sys.executable, "tools/study_rounds.py", "results/no_such_study/evals"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "EVALS_DIR 'results/no_such_study/evals': no such folder" in bad.stderr


PAIRED = "results/performance/detection_rate_paired"


def _paired(before: str, after: str, keys: str = "success,platform") -> dict:
    import json

    p = subprocess.run([sys.executable, "tools/paired_outcomes.py", before, after, "--keys", keys],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.splitlines()[-1])


def test_paired_outcomes_of_the_committed_reach_trials_at_10_hz():
    """The reach study's Flow trials against the same 60 seeds at the 10 Hz detection rate."""
    s = _paired("results/reach/evals/flow20_in,results/reach/evals/flow20_out",
                f"{PAIRED}/reach_after_in,{PAIRED}/reach_after_out")
    assert s["paired"] == 60 and s["equal"] == 60 and s["success_before"] == s["success_after"] == 54


def test_paired_outcomes_count_a_flipped_trial_and_where_traces_part(tmp_path):
    import json

    recs = [json.loads(line) for line in (ROOT / f"{PAIRED}/reach_after_in/trials.jsonl").open()][:5]
    before, after = tmp_path / "b", tmp_path / "a"
    for d, flip in ((before, False), (after, True)):
        d.mkdir()
        with (d / "trials.jsonl").open("w") as f:
            for k, r in enumerate(recs):
                r = dict(r, overlap_trace=[0.5] * 10 if d is before else [0.5] * 6 + [0.4] * 4)
                if flip and k == 2:
                    r["success"] = not r["success"]
                f.write(json.dumps(r) + "\n")
    s = _paired(str(before), str(after), "success")
    assert s["paired"] == 5 and s["equal"] == 4 and s["differ"] == [recs[2]["seed"]]
    assert set(s["traces_part_at_s"].values()) == {6}
