"""Train the shipped Stable-Baselines3 example models (policies/sb3/), each with its own command.

    python examples/train_sb3.py td3-pendulum        # TD3 on Pendulum-v1: a few minutes on 2 cores
    python examples/train_sb3.py sac-pendulum        # SAC on Pendulum-v1
    python examples/train_sb3.py td3-hopper          # TD3 on MuJoCo Hopper-v5: about 15 minutes on 2 cores
    python examples/train_sb3.py ppo-mountaincar     # PPO on MountainCarContinuous-v0 (with VecNormalize)

Needs the sb3 extra (`pip install '.[sb3]'`, done by `make install`). The models are written with
SB3's own `model.save` (a zip this toolkit reads without unpickling: certify/foreign/sb3_zip.py).
Same seed, same model: torch is set to one thread and deterministic algorithms.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

RECIPES = {
    # name: (algorithm, env id, timesteps, kwargs); small nets keep the Lipschitz programs quick
    "td3-pendulum": ("TD3", "Pendulum-v1", 15_000, dict(learning_rate=1e-3, gamma=0.98, learning_starts=1_000,
                                                         policy_kwargs=dict(net_arch=[64, 64]))),
    "sac-pendulum": ("SAC", "Pendulum-v1", 12_000, dict(learning_rate=1e-3, gamma=0.98, learning_starts=1_000,
                                                         policy_kwargs=dict(net_arch=[64, 64]))),
    "td3-hopper": ("TD3", "Hopper-v5", 100_000, dict(learning_rate=1e-3, learning_starts=10_000,
                                                     policy_kwargs=dict(net_arch=[64, 64]))),
    "ppo-mountaincar": ("PPO", "MountainCarContinuous-v0", 60_000, dict(n_steps=1024, batch_size=64, use_sde=True,
                                                                       policy_kwargs=dict(net_arch=[64, 64]))),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recipe", choices=sorted(RECIPES))
    ap.add_argument("--out", default=None, help="model path (default policies/sb3/<recipe>.zip)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    import numpy as np
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    algo, env_id, steps, kwargs = RECIPES[a.recipe]
    out = Path(a.out or Path(__file__).resolve().parents[1] / "policies" / "sb3" / f"{a.recipe}.zip")
    out.parent.mkdir(parents=True, exist_ok=True)
    if algo == "TD3":
        import gymnasium as gym

        m = int(np.prod(gym.make(env_id).action_space.shape))
        kwargs = {**kwargs, "action_noise": NormalActionNoise(np.zeros(m), 0.1 * np.ones(m))}
    if a.recipe == "ppo-mountaincar":
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import VecNormalize

        env = VecNormalize(make_vec_env(env_id, n_envs=1, seed=a.seed), norm_reward=False)
    else:
        env = env_id
    model = getattr(sb3, algo)("MlpPolicy", env, seed=a.seed, verbose=0, **kwargs)
    model.learn(total_timesteps=steps, progress_bar=False)
    model.save(out)
    if a.recipe == "ppo-mountaincar":
        env.save(str(out.with_suffix(".vecnormalize.pkl")))
    print(f"wrote {out} ({algo} on {env_id}, {steps} steps, seed {a.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
