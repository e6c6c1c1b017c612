#!/bin/bash
# Before and after, alternating process by process, 3 rounds: bench camera and bench loop
# --task reach. BEFORE is a checkout of the parent commit (git worktree add <dir> <commit>);
# after is this repository. The output of the session's run is beside this file (…_ab.txt),
# its trees labelled "before" and "main".
#
#   bash results/performance/2026-12-21_threshold_windows_ab.sh BEFORE
set -eu
before=$(cd "$1" && pwd)
after=$(cd "$(dirname "$0")/../.." && pwd)
for r in 1 2 3; do
  for label in before main; do
    if [ "$label" = before ]; then cd "$before"; else cd "$after"; fi
    echo "== $label round $r camera: $(python run.py bench camera --json 2>/dev/null | tail -1 | python -c 'import json,sys; d=json.load(sys.stdin); print({k: d[k] for k in ("ms_per_frame","render_ms","detect_ms","cpu_ms_per_frame","pos_err_m_median","rot_err_deg_median","rot_err_deg_p90","detect_rate","occlusion_tau_ok")})')"
    echo "== $label round $r loop: $(python run.py bench loop --task reach --duration 20 --json 2>/dev/null | tail -1 | python -c 'import json,sys; d=json.load(sys.stdin); print({k: d[k] for k in ("real_time_factor","cpu_s_per_sim_s","camera_render","tag_detection","camera_and_detection")})')"
  done
done
