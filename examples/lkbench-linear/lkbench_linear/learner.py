"""The model ``linear-lidar-pid`` trains: stable-baselines3 PPO, linear heads on the flattened LiDAR and PID."""

from stable_baselines3 import PPO

from lkbench_linear import LinearSettings


def build(env, settings: LinearSettings, seed: int, device: str, tensorboard_log: str | None, steps: int) -> PPO:
    """A fresh model on the vectorised ``env`` (lkbench's learner builder signature).

    ``MultiInputPolicy`` concatenates the flattened ``lidar`` and ``pid`` vectors; with no hidden layer
    (``net_arch=[]``) the action mean and the value are each one linear layer on them.
    """
    return PPO(
        "MultiInputPolicy",
        env,
        learning_rate=settings.learning_rate,
        n_steps=settings.n_steps,
        batch_size=settings.batch_size,
        n_epochs=settings.n_epochs,
        gamma=settings.gamma,
        policy_kwargs={"net_arch": [], "log_std_init": settings.log_std_init},
        tensorboard_log=tensorboard_log,
        seed=seed,
        device=device,
    )
