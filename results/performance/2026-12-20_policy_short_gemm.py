"""Before/after, in one process: `bench policy` with the short-output convolutions as one
matrix product (policies/inference.py SHORT_OUTPUT = 8, after) and with every convolution on
ATen's direct kernel (SHORT_OUTPUT = 0, before), interleaved over rounds so that the VM's
drift reaches both alike. Prints each round's figures and the medians over rounds.

    python results/performance/2026-12-20_policy_short_gemm.py [rounds]
"""
import json
import sys

import numpy as np

from policies import inference
from policies.bench import bench_policy

KEYS = ("flow20_cpu_ms_median", "ddpm100_cpu_ms_median", "ddim20_cpu_ms_median",
        "supervised_cpu_ms_median")


def main(rounds: int) -> None:
    runs = {"before": [], "after": []}
    for r in range(rounds):
        for name, short in (("before", 0), ("after", 8)):
            inference.SHORT_OUTPUT = short
            fig = bench_policy()
            runs[name].append(fig)
            print(json.dumps({"round": r, "variant": name, **{k: fig[k] for k in KEYS}}))
    print(json.dumps({name: {k: round(float(np.median([f[k] for f in figs])), 3) for k in KEYS}
                      for name, figs in runs.items()}))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 3)
