#!/usr/bin/env bash
# Session 15's figures before (a worktree of 9760d03, the session's start) and after (this
# tree), the two trees' processes alternating over ROUNDS rounds so that the VM's drift
# reaches both alike. One JSON line per command: {"tree", "command", figures...}.
#   git worktree add /tmp/before 9760d03
#   bash results/performance/2026-12-20_session15_before_after.sh /tmp/before [ROUNDS]
set -euo pipefail
before=$1; rounds=${2:-3}; after=$(cd "$(dirname "$0")/../.." && pwd)
keys='["real_time_factor","camera_render","tag_detection","seiko_retargeting","seiko_controller","plant_and_rest","ms_per_frame","cpu_ms_per_frame","detect_rate","pos_err_m_median","retarget_ms_median","controller_ms_median","reach_gain_m","release_max_step_n","flow20_ms_median","ddpm100_ms_median","flow20_cpu_ms_median","ddpm100_cpu_ms_median"]'
for r in $(seq "$rounds"); do
  for tree in "$before" "$after"; do
    name=$([ "$tree" = "$before" ] && echo before || echo after)
    for cmd in "bench loop --task reach --duration 20" "bench loop --task tbox --duration 20" \
               "bench camera" "bench policy" "bench seiko"; do
      (cd "$tree" && python run.py $cmd --json 2>/dev/null | grep '^{' | tail -1) | python -c "
import json, sys
r = json.loads(sys.stdin.read()); keys = json.loads('$keys')
print(json.dumps({'round': $r, 'tree': '$name', 'command': '$cmd', **{k: r[k] for k in keys if k in r}}))"
    done
  done
done
