"""The project's tasks as Gymnasium environments (`pip install -e '.[gym]'`).

    import gymnasium as gym
    import envs                      # registers TalosReach-v0, TalosTBox-v0, TalosUBox-v0, TalosDishwasher-v0
    env = gym.make("TalosReach-v0")
    obs, info = env.reset(seed=10000)

Each wraps the same closed loop as `run.py sim` and `eval` (envs/talos.py). Importing this
package needs gymnasium; the rest of the project does not.
"""
from __future__ import annotations

from envs.talos import ENV_IDS, TalosEnv, register

register()

__all__ = ["ENV_IDS", "TalosEnv", "register"]
