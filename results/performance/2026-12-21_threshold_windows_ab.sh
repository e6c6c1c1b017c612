#!/bin/bash
# Before (a copy of the parent commit in /work/before) and after (this tree in /work/main),
# alternating process by process, 3 rounds: bench camera and bench loop --task reach.
# Output beside this file (…_ab.txt).
for r in 1 2 3; do
  for tree in before main; do
    cd /work/$tree
    echo "== $tree round $r camera: $(python run.py bench camera --json 2>/dev/null | tail -1 | python -c 'import json,sys; d=json.load(sys.stdin); print({k: d[k] for k in ("ms_per_frame","render_ms","detect_ms","cpu_ms_per_frame","pos_err_m_median","rot_err_deg_median","rot_err_deg_p90","detect_rate","occlusion_tau_ok")})')"
    echo "== $tree round $r loop: $(python run.py bench loop --task reach --duration 20 --json 2>/dev/null | tail -1 | python -c 'import json,sys; d=json.load(sys.stdin); print({k: d[k] for k in ("real_time_factor","cpu_s_per_sim_s","camera_render","tag_detection","camera_and_detection")})')"
  done
done
