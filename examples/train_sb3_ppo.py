"""Train PPO with plain stable-baselines3 on ``lkbench/LaneKeeping-v0``, then evaluate it under lkbench's protocol.

    python examples/train_sb3_ppo.py --steps 2048 --out out/sb3-ppo
    lkbench eval --policy out/sb3-ppo/model.zip --scenario curved-traffic --budget quick --trials 20 \\
        --name sb3-ppo --out out/sb3-ppo-eval

The environment is built on the scenario with the ``quick`` budget's camera (64 px), so that the
evaluation (``--budget quick``) drives it on the observation the built-in methods of that budget see
and ``lkbench compare`` puts it beside them. Nothing here is lkbench's but the environment.
"""

import argparse
from pathlib import Path

import gymnasium as gym
from stable_baselines3 import PPO

import lkbench  # noqa: F401  (registers lkbench/LaneKeeping-v0)
from lkbench.plan import budget_scenario
from lkbench.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="curved-traffic", help="a shipped scenario's name or a scenario file")
    parser.add_argument("--budget", default="quick", help="whose camera the policy observes (lkbench run's budgets)")
    parser.add_argument("--steps", type=int, default=2048, help="training steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/sb3-ppo", help="folder of model.zip")
    args = parser.parse_args()

    env = gym.make("lkbench/LaneKeeping-v0", scenario=budget_scenario(load_scenario(args.scenario), args.budget))
    model = PPO("MultiInputPolicy", env, n_steps=min(2048, args.steps), batch_size=64, seed=args.seed, device="cpu")
    model.learn(args.steps)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    model.save(Path(args.out) / "model.zip")
    print(f"wrote {Path(args.out) / 'model.zip'}")


if __name__ == "__main__":
    main()
