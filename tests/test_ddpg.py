"""The DDPG baseline's DrQ-v2 pieces: an encoder only the critic trains, exploration noise that decays."""

import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env

from baselines.ddpg import CriticEncoderPolicy, DecayingNormalNoise, NStepDictReplayBuffer, PixelDDPG, build_ddpg
from baselines.registry import METHODS, DDPGSettings
from lkbench.protocol import method_env
from tests.test_runner import TINY


@pytest.fixture(autouse=True)
def one_thread():
    torch.set_num_threads(1)


def _model(**settings) -> PixelDDPG:
    env = make_vec_env(lambda: method_env(METHODS["ddpg"], TINY), n_envs=1, seed=0)
    defaults = {"learning_starts": 20, "batch_size": 16, "precision": "fp32"}
    return build_ddpg(
        env, DDPGSettings(**{**defaults, **settings}), seed=0, device="cpu", tensorboard_log=None, steps=200
    )


def _parameter_ids(optimizer) -> set[int]:
    return {id(p) for group in optimizer.param_groups for p in group["params"]}


def test_noise_falls_linearly_then_stays():
    noise = DecayingNormalNoise(2, start_std=1.0, end_std=0.2, steps=4)
    stds = []
    for _ in range(6):
        stds.append(noise.std)
        assert noise().shape == (2,)
    assert stds == pytest.approx([1.0, 0.8, 0.6, 0.4, 0.2, 0.2])
    np.random.seed(0)
    draws = np.stack([DecayingNormalNoise(2, 0.3, 0.3, 1)() for _ in range(4000)])
    assert draws.std() == pytest.approx(0.3, rel=0.05)


def test_the_critic_alone_trains_the_shared_encoder():
    model = _model(encoder="critic")
    policy = model.policy
    assert isinstance(policy, CriticEncoderPolicy)
    encoder = policy.critic.features_extractor
    assert policy.actor.features_extractor is encoder
    assert policy.actor_target.features_extractor is policy.critic_target.features_extractor is not encoder
    encoder_ids = {id(p) for p in encoder.parameters()}
    assert encoder_ids <= _parameter_ids(policy.critic.optimizer)
    assert not encoder_ids & _parameter_ids(policy.actor.optimizer)
    assert {id(p) for p in policy.actor.mu.parameters()} <= _parameter_ids(policy.actor.optimizer)

    # The actor's loss leaves no gradient on the encoder; the critic's does.
    obs = {key: torch.as_tensor(np.repeat(value, 4, axis=0)) for key, value in model.env.reset().items()}
    policy.actor.optimizer.zero_grad()
    policy.critic.optimizer.zero_grad()
    (-policy.critic.q1_forward(obs, policy.actor(obs)).mean()).backward()
    assert all(p.grad is None for p in encoder.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.actor.mu.parameters())
    policy.critic(obs, torch.zeros(4, 2))[0].mean().backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in encoder.parameters())


def test_a_critic_encoder_model_trains_saves_and_loads(tmp_path):
    model = _model(encoder="critic", action_noise_std=0.1, action_noise_final_std=0.05, n_steps=3)
    assert isinstance(model.replay_buffer, NStepDictReplayBuffer) and model.replay_buffer.n_steps == 3
    encoder = model.policy.critic.features_extractor
    before = [p.detach().clone() for p in encoder.parameters()]
    model.learn(60)
    assert any(not torch.equal(a, b) for a, b in zip(encoder.parameters(), before))
    assert model.action_noise.calls == 60 and model.action_noise.std == pytest.approx(0.1 - 0.05 * 60 / 200)
    model.save(tmp_path / "model.zip")
    loaded = PixelDDPG.load(tmp_path / "model.zip")
    assert isinstance(loaded.policy, CriticEncoderPolicy)
    assert loaded.policy.actor.features_extractor is loaded.policy.critic.features_extractor
    obs = model.env.reset()
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])


def test_separate_encoders_are_stable_baselines3s_default():
    policy = _model(encoder="separate", pre_tanh_penalty=0.0).policy
    assert type(policy).__name__ == "MultiInputPolicy"
    assert policy.actor.features_extractor is not policy.critic.features_extractor


def test_n_step_returns_stop_at_the_episode_end_and_at_the_newest_step():
    from gymnasium import spaces
    from stable_baselines3.common.buffers import DictReplayBuffer

    space, action_space = spaces.Dict({"x": spaces.Box(-10, 10, (1,), np.float32)}), spaces.Box(-1, 1, (1,))
    buffer = NStepDictReplayBuffer(10, space, action_space, n_steps=3, gamma=0.5)
    one_step = NStepDictReplayBuffer(10, space, action_space, n_steps=1, gamma=0.5)
    library = DictReplayBuffer(10, space, action_space)
    # Steps 0-5: rewards 1..6; the episode ends at step 2 (terminal) and is truncated at step 4.
    for t, (done, truncated) in enumerate([(0, 0), (0, 0), (1, 0), (0, 0), (1, 1), (0, 0)]):
        for replay in (buffer, one_step, library):
            replay.add(
                {"x": np.array([[t]], np.float32)},
                {"x": np.array([[t + 0.5]], np.float32)},
                np.array([[0.0]], np.float32),
                np.array([t + 1.0], np.float32),
                np.array([done], np.float32),
                [{"TimeLimit.truncated": bool(truncated)}],
            )
    rows = np.array([0, 1, 2, 3, 5])
    ours, theirs = one_step._get_samples(rows), library._get_samples(rows)
    for field in ("rewards", "dones", "actions"):
        assert torch.equal(getattr(ours, field), getattr(theirs, field))
    assert torch.equal(ours.next_observations["x"], theirs.next_observations["x"])
    assert ours.discounts.flatten().tolist() == [0.5] * 5

    sample = buffer._get_samples(rows)
    returns = sample.rewards.flatten().tolist()
    assert returns == pytest.approx([1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3, 4 + 0.5 * 5, 6])
    assert sample.discounts.flatten().tolist() == pytest.approx([0.125, 0.25, 0.5, 0.25, 0.5])
    assert sample.next_observations["x"].flatten().tolist() == [2.5, 2.5, 2.5, 4.5, 5.5]
    # Terminal at step 2: no bootstrap; step 4 was a truncation: bootstrap (done 0).
    assert sample.dones.flatten().tolist() == [1, 1, 1, 0, 0]
    assert sample.observations["x"].flatten().tolist() == [0, 1, 2, 3, 5]


def test_the_shared_encoder_update_runs_the_encoder_twice_per_batch_and_learns(monkeypatch):
    model = _model(encoder="critic")
    model.learn(40)  # fills the buffer past learning_starts
    encoder, target_encoder = model.policy.critic.features_extractor, model.policy.critic_target.features_extractor
    calls = {"online": 0, "target": 0}
    for name, module in (("online", encoder), ("target", target_encoder)):
        module.register_forward_hook(lambda *_, name=name: calls.__setitem__(name, calls[name] + 1))
    mu_before = [p.detach().clone() for p in model.policy.actor.mu.parameters()]
    target_before = [p.detach().clone() for p in target_encoder.parameters()]
    model.train(gradient_steps=3, batch_size=8)
    assert calls == {"online": 3, "target": 3}
    assert any(not torch.equal(a, b) for a, b in zip(model.policy.actor.mu.parameters(), mu_before))
    # Soft updates move the target encoder by tau of the way, once per step.
    assert any(not torch.equal(a, b) for a, b in zip(target_encoder.parameters(), target_before))


def _saturated_pre_tanh_square(penalty: float) -> float:
    """Mean squared pre-tanh output after 30 updates from an actor pushed deep into tanh's flat end."""
    model = _model(encoder="critic", pre_tanh_penalty=penalty, learning_rate=1e-2)
    model.learn(40)
    with torch.no_grad():
        model.policy.actor.mu[-2].bias.fill_(6.0)  # the last linear layer, before the tanh
    model.train(gradient_steps=30, batch_size=8)
    return float(model.logger.name_to_value["train/actor_pre_tanh_square"])


def test_the_pre_tanh_penalty_pulls_a_saturated_actor_back():
    torch.manual_seed(0)
    without = _saturated_pre_tanh_square(0.0)
    torch.manual_seed(0)
    with_penalty = _saturated_pre_tanh_square(1.0)
    # Started at 6^2 = 36: the critic's gradient (through tanh'(6) = 2.5e-5) does not bring it back, the penalty does.
    assert with_penalty < 36 / 2 and without > 2 * with_penalty


def test_the_pre_tanh_penalty_needs_the_critic_trained_encoder():
    assert DDPGSettings().pre_tanh_penalty == 0.01 and DDPGSettings().encoder == "critic"
    with pytest.raises(ValueError, match="with encoder: separate set pre_tanh_penalty=0"):
        DDPGSettings(encoder="separate")  # the default penalty: the settings say what to change
    model = _model(encoder="separate", pre_tanh_penalty=0.0)
    model.pre_tanh_penalty = 0.1  # a PixelDDPG built without the settings checks its own
    with pytest.raises(ValueError, match="pre_tanh_penalty needs encoder: critic"):
        model.learn(40)


def test_a_saved_replay_buffer_loads_back_with_its_newest_step_ending_the_episode(tmp_path):
    from gymnasium import spaces

    space = spaces.Dict({"x": spaces.Box(-10, 10, (2,), np.float32), "image": spaces.Box(0, 255, (1, 2, 2), np.uint8)})
    action_space = spaces.Box(-1, 1, (1,))
    saved = NStepDictReplayBuffer(4, space, action_space, n_steps=3, gamma=0.5)
    for t in range(6):  # wraps round: full, writing at row 2
        saved.add(
            {"x": np.full((1, 2), t, np.float32), "image": np.full((1, 1, 2, 2), t, np.uint8)},
            {"x": np.full((1, 2), t + 0.5, np.float32), "image": np.full((1, 1, 2, 2), t + 1, np.uint8)},
            np.array([[t / 10]], np.float32),
            np.array([t + 1.0], np.float32),
            np.array([0.0], np.float32),
            [{}],
        )
    saved.save_to(tmp_path / "replay")
    loaded = NStepDictReplayBuffer(4, space, action_space, n_steps=3, gamma=0.5)
    assert loaded.load_from(tmp_path / "replay") == 4
    assert (loaded.pos, loaded.full) == (2, True)
    for key in ("x", "image"):
        assert np.array_equal(loaded.observations[key], saved.observations[key])
        assert np.array_equal(loaded.next_observations[key], saved.next_observations[key])
    assert np.array_equal(loaded.actions, saved.actions) and np.array_equal(loaded.rewards, saved.rewards)
    # Step 5 (row 1), the newest, now ends its episode as a time-out: it bootstraps, returns stop there.
    assert loaded.dones[:, 0].tolist() == [0, 1, 0, 0] and loaded.timeouts[:, 0].tolist() == [0, 1, 0, 0]
    loaded.add(
        {"x": np.full((1, 2), 9, np.float32), "image": np.zeros((1, 1, 2, 2), np.uint8)},
        {"x": np.full((1, 2), 9.5, np.float32), "image": np.zeros((1, 1, 2, 2), np.uint8)},
        np.array([[0.0]], np.float32),
        np.array([100.0], np.float32),
        np.array([0.0], np.float32),
        [{}],
    )
    sample = loaded._get_samples(np.array([0, 1]))  # steps 4 and 5, the resumed run's first step after them
    assert sample.rewards.flatten().tolist() == pytest.approx([5 + 0.5 * 6, 6])
    assert sample.dones.flatten().tolist() == [0, 0]

    empty = NStepDictReplayBuffer(4, space, action_space)
    empty.save_to(tmp_path / "empty")
    assert NStepDictReplayBuffer(4, space, action_space).load_from(tmp_path / "empty") == 0
    with pytest.raises(ValueError, match=r"replay buffer of 4 x 1 transitions \(this run's holds 8 x 1\)"):
        NStepDictReplayBuffer(8, space, action_space).load_from(tmp_path / "replay")
