"""What a policy's support decision reads: its contact output γ probed on recorded states.

    python tools/trial_trace.py --task ubox --policy results/tbox/checkpoints/flow --seed 10021 \
        --mode shared --duration 120 --save /tmp/s10021.npz
    python tools/contact_probe.py --policy results/tbox/checkpoints/flow /tmp/s10021.npz [more.npz ...]

The states are those the policy saw in the saved trials (`trial_trace.py --save`), one every
--every seconds. For each, γ is the largest contact output the policy asks for over the part of
its trajectory that runs before the next inference (systems/policy_runner.INFERENCE_PERIOD_S),
with the sampling noise fixed, so that a change of γ is the input's alone. Two probes:

- **Which inputs the decision reads** (permutation importance): one block of the state (a
  hand's position, the contact state c, a tag's pose ...) is shuffled across the states, the
  rest kept, and the mean |Δγ| and the fraction of decisions that flip (γ against the
  stitcher's enable threshold, policies/stitching.ContactHysteresis) are printed. A block the
  decision does not read changes nothing; neither does one that never varies in the states,
  which the table marks.
- **Does it answer the operator's reach** (results/ubox/NOTES.md): in the states with the
  support off, one number of the state (--move, by default the left hand's commanded x) is
  set to each --to and the fraction of states whose γ would put the support down is printed.

The last line is the figures as JSON.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.errors import UserError  # noqa: E402
from policies import features  # noqa: E402
from policies.stitching import ContactHysteresis  # noqa: E402

GAMMA = features.action_names().index("right_hand.gamma")   # the action column of the support's γ
VARIES = 1e-3   # a block varies if some number of it spans this much of its normalised [-1, 1]


def state_blocks(tag_ids) -> dict[str, list[int]]:
    """The state's columns by what they mean (policies/features.py's order)."""
    names = features.state_names(tag_ids)
    blocks: dict[str, list[int]] = {}
    for i, name in enumerate(names):
        owner, _, what = name.partition(".")
        kind = {"x": "position", "y": "position", "z": "position", "rot6d": "rotation"}.get(what.split(".")[0], what)
        blocks.setdefault(f"{owner}.{kind}", []).append(i)
    return blocks


def load_states(paths, *, tag_ids, every: float) -> np.ndarray:
    out = []
    for path in paths:
        try:
            frames = dict(np.load(path))
        except (OSError, ValueError) as e:
            raise UserError(f"frames {path!s}: cannot read it as an .npz of trial_trace.py --save ({e})") from e
        if "timestamp" not in frames:
            raise UserError(f"frames {path!s}: no 'timestamp'; expected the signals trial_trace.py --save writes")
        try:
            states = features.encode_state(frames, tag_ids=tag_ids)
        except UserError as e:
            raise UserError(f"frames {path!s}: {e}") from e
        t = np.ravel(frames["timestamp"])
        step = max(1, int(round(every / max(np.median(np.diff(t)), 1e-9)))) if len(t) > 1 else 1
        out.append(states[::step])
    return np.concatenate(out)


def probe(policy, states: np.ndarray, *, horizon_steps: int, move: str = "left_hand.x", to=(),
          repeats: int, seed: int) -> dict:
    enable = ContactHysteresis().enable
    names = features.state_names(policy.tag_ids)
    if move not in names:
        raise UserError(f"--move {move!r}: not a state number of this policy; expected one of {names}")
    moved_column = names.index(move)

    def gamma(s):
        policy.reseed(seed)
        return policy.predict_batch(s)[:, :horizon_steps + 1, GAMMA].max(axis=1)

    base = gamma(states)
    spread = np.ptp(policy.normalizer.normalize_state(states), axis=0)   # in the network's units
    rng = np.random.default_rng(seed)
    reads = {}
    for name, cols in state_blocks(policy.tag_ids).items():
        change, flips = [], []
        for _ in range(repeats):
            shuffled = states.copy()
            shuffled[:, cols] = states[rng.permutation(len(states))][:, cols]
            g = gamma(shuffled)
            change.append(np.mean(np.abs(g - base)))
            flips.append(np.mean((g >= enable) != (base >= enable)))
        reads[name] = {"mean_abs_dgamma": round(float(np.mean(change)), 4),
                       "decisions_flipped": round(float(np.mean(flips)), 4),
                       # a block that never varies in these states cannot show what γ reads
                       "varies": bool(spread[cols].max() > VARIES)}
    c = states[:, names.index("right_hand.contact")]
    off = states[c < 0.5]
    moved_enables = {}
    for value in to if len(off) else ():
        moved = off.copy()
        moved[:, moved_column] = value
        moved_enables[f"{value:.2f}"] = round(float(np.mean(gamma(moved) >= enable)), 4)
    return {"states": int(len(states)), "support_on_fraction": round(float(np.mean(c >= 0.5)), 4),
            "gamma_enables_fraction": round(float(np.mean(base >= enable)), 4),
            "reads": reads, "support_off_states": int(len(off)), "moved": move,
            "support_off_enables_at": moved_enables}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", required=True, metavar="CKPT", help="a checkpoint directory of run.py train")
    p.add_argument("frames", nargs="+", metavar="NPZ", help="trials saved by tools/trial_trace.py --save")
    p.add_argument("--sampler", default=None)
    p.add_argument("--every", type=float, default=1.0, help="s between two probed states")
    p.add_argument("--move", default="left_hand.x", metavar="NAME",
                   help="the state number set to each --to in the support-off states (policies/features.state_names)")
    p.add_argument("--to", type=float, nargs="+", default=[0.40, 0.50, 0.58, 0.64, 0.70], metavar="V",
                   help="its values (default: the left hand's x from near to beyond the 0.58 m far reach)")
    p.add_argument("--repeats", type=int, default=3, help="shuffles per block")
    p.add_argument("--seed", type=int, default=0, help="of the sampling noise and the shuffles")
    a = p.parse_args(argv)
    if a.every <= 0 or a.repeats < 1:
        p.error("--every must be > 0 and --repeats ≥ 1")
    try:
        from policies.inference import Policy
        from systems.policy_runner import INFERENCE_PERIOD_S

        policy = Policy.load(a.policy, sampler=a.sampler, seed=a.seed)
        states = load_states(a.frames, tag_ids=policy.tag_ids, every=a.every)
        out = probe(policy, states, horizon_steps=int(round(INFERENCE_PERIOD_S / policy.step_dt)),
                    move=a.move, to=a.to, repeats=a.repeats, seed=a.seed)
    except UserError as e:
        print(f"contact_probe: {e}", file=sys.stderr)
        return 2
    print(f"{out['states']} states; support on in {out['support_on_fraction']:.2f}; "
          f"γ would put it down in {out['gamma_enables_fraction']:.2f}")
    print("| state block | mean |Δγ| when shuffled | decisions flipped |\n|---|---|---|")
    for name, r in sorted(out["reads"].items(), key=lambda kv: -kv[1]["mean_abs_dgamma"]):
        note = "" if r["varies"] else " (constant in these states)"
        print(f"| {name}{note} | {r['mean_abs_dgamma']:.3f} | {r['decisions_flipped']:.2f} |")
    for value, f in out["support_off_enables_at"].items():
        print(f"{a.move} := {value}: γ puts the support down in {f:.2f} of the {out['support_off_states']} support-off states")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
