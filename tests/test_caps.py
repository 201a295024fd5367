"""CAPS: the terms by hand, the next states of a rollout, the noise's units, the gradient carried through
stable-baselines3's update, the learners smoother with the temporal term, and its settings on the command line."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv
from symmetric_env import SymmetricLaneEnv, observation_of
from test_vl_safe import SafetyInfo

from baselines.caps import CAPS, NO_CAPS, CAPSRolloutBuffer, PolicyCAPSLoss, action_distance, attach_loss, next_rows
from baselines.ddpg import CriticEncoderPolicy, NStepDictReplayBuffer, PixelDDPG
from baselines.extractor import FusedExtractor
from baselines.fuse_ppo import MirrorPPO, policy_kwargs
from baselines.registry import CAPS_SETTINGS, METHODS, DDPGSettings, PPOSettings, VLSafeSettings
from baselines.vl_safe import CostCriticPolicy, VLSafePPO
from lkbench.cli import main


@pytest.fixture(autouse=True)
def one_thread():
    th.set_num_threads(1)


def test_the_distance_is_euclidean_not_squared():
    steering = th.tensor([[0.0, 0.5], [0.1, 0.5], [0.2, 0.5], [0.3, 0.5]])
    # Consecutive actions 0.1 apart: L_T is 0.1 (it would be 0.01 squared).
    assert action_distance(steering[:-1], steering[1:]).item() == pytest.approx(0.1)
    assert action_distance(th.tensor([[0.0, 0.0]]), th.tensor([[0.3, 0.4]])).item() == pytest.approx(0.5)
    assert action_distance(th.zeros(0, 2), th.zeros(0, 2)).item() == 0.0


def test_the_terms_pair_rows_with_their_next_states_and_noisy_copies():
    caps = CAPS(temporal=2.0, spatial=0.5)
    actions = th.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    paired = th.tensor([True, False, True])  # row 1 ended its episode
    # pi of the compared states: the next states of rows 0 and 2, then the three noisy copies.
    compared = th.tensor([[0.3, 0.4], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    loss = caps.loss(actions, paired, compared)
    assert loss.temporal.item() == pytest.approx((0.5 + 1.0) / 2)
    assert loss.spatial.item() == pytest.approx(1 / 3)
    assert loss.total.item() == pytest.approx(2.0 * 0.75 + 0.5 / 3)
    only_spatial = CAPS(spatial=1.0).loss(actions, paired, compared[2:])
    assert only_spatial.temporal is None and only_spatial.total.item() == pytest.approx(1 / 3)
    assert not NO_CAPS.active and CAPS(temporal=0.1).active
    with pytest.raises(ValueError, match="must be >= 0"):
        CAPS(temporal=-0.1)


def test_next_rows_stop_at_episode_ends_and_segment_ends_in_the_flattened_layout():
    starts = np.zeros((4, 2), dtype=np.float32)
    starts[0, 0] = starts[2, 1] = 1  # env 1's episode ends at its step 1
    # Flattened env by env: env 0's steps are rows 0-3, env 1's rows 4-7.
    assert next_rows(starts, 4).tolist() == [1, 2, 3, -1, 5, -1, 7, -1]
    # Two segments of 2 (a rollout of 2 steps and its mirror twins): no pair across the halves.
    assert next_rows(starts, 2).tolist() == [1, -1, 3, -1, 5, -1, 7, -1]
    # The layout is stable-baselines3's own flattening.
    steps = np.arange(8, dtype=np.float32).reshape(4, 2, 1)  # step t of env e holds 2t + e
    flat = DictRolloutBuffer.swap_and_flatten(steps).flatten()
    rows = next_rows(starts, 4)
    assert all(flat[rows[i]] == flat[i] + 2 for i in np.flatnonzero(rows >= 0))


def test_the_noise_is_sigma_in_the_extractors_units_within_the_bounds():
    space = spaces.Dict(
        {
            "image": spaces.Box(0, 255, (3, 16, 16), dtype=np.uint8),
            "lidar": spaces.Box(0.0, 1.0, (180,), dtype=np.float32),
            "semantic": spaces.Box(0, 100, (6,), dtype=np.int64),
        }
    )
    observations = {
        "image": th.full((64, 3, 16, 16), 128.0),
        "lidar": th.full((64, 180), 0.5),
        "semantic": th.randint(0, 100, (64, 6)).float(),
    }
    th.manual_seed(0)
    noisy = CAPS(spatial=1.0, spatial_sigma=0.1).perturbed(observations, space)
    # The CNN reads the image / 255: its noise is 0.1 of that, as the LiDAR's is 0.1 of its range.
    assert ((noisy["image"] - 128.0) / 255.0).std().item() == pytest.approx(0.1, rel=0.03)
    assert (noisy["lidar"] - 0.5).std().item() == pytest.approx(0.1, rel=0.03)
    assert th.equal(noisy["semantic"], observations["semantic"])  # token ids are not perturbed
    edge = CAPS(spatial=1.0, spatial_sigma=0.5).perturbed({"lidar": th.ones(64, 180)}, space)
    assert edge["lidar"].max().item() == 1.0 and edge["lidar"].min().item() >= 0.0


def test_a_carried_loss_adds_its_gradient_to_the_loss_that_uses_the_carrier():
    th.manual_seed(0)
    net = th.nn.Linear(3, 1)
    x, advantages = th.randn(8, 3), th.randn(8)

    def ppo_like(adv: th.Tensor) -> th.Tensor:  # normalised advantages times a ratio, as SB3's PPO
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        ratio = th.exp(net(x).flatten())
        return -th.min(adv * ratio, adv * th.clamp(ratio, 0.8, 1.2)).mean()

    def extra() -> th.Tensor:
        return net(x).pow(2).mean()

    net.zero_grad()
    carried = ppo_like(attach_loss(advantages, 3.0 * extra()))
    carried.backward()
    through_the_carrier = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    plain = ppo_like(advantages)
    (plain + 3.0 * extra()).backward()
    assert carried.item() == plain.item()  # the carrier's values, and so the loss, are unchanged
    for a, b in zip(through_the_carrier, (p.grad for p in net.parameters())):
        th.testing.assert_close(a, b)


TINY = {"n_steps": 32, "batch_size": 16, "n_epochs": 2}


def test_with_both_weights_zero_the_update_is_stable_baselines3s():
    """Zero weights (any sigma) leave MirrorPPO's update SB3's own, bit for bit, on SB3's own buffer."""

    def model(cls, **kwargs):
        env = DummyVecEnv([SymmetricLaneEnv])
        return cls("MultiInputPolicy", env, policy_kwargs=policy_kwargs(), seed=0, **TINY, **kwargs)

    plain = model(PPO).learn(total_timesteps=64)
    zero = model(MirrorPPO, mirror=False, caps=CAPS(0.0, 0.0, spatial_sigma=0.3)).learn(total_timesteps=64)
    assert type(zero.rollout_buffer) is DictRolloutBuffer
    for (name, a), b in zip(plain.policy.state_dict().items(), zero.policy.state_dict().values()):
        assert th.equal(a, b), name
    # With a term on, the buffer pairs steps and the update logs the terms.
    both = model(MirrorPPO, mirror=False, caps=CAPS(0.5, 0.5)).learn(total_timesteps=64)
    assert isinstance(both.rollout_buffer, CAPSRolloutBuffer)
    assert {"train/caps_temporal_loss", "train/caps_spatial_loss"} <= set(both.logger.name_to_value)


KEYS = ("image", "lidar", "pid")
SWEEP = {key: th.as_tensor(np.stack([observation_of(x)[key] for x in np.linspace(-0.9, 0.9, 37)])) for key in KEYS}
"""A fixed batch of consecutive states: the offset swept across the lane in steps of 0.05."""


def _action_jumps(model) -> float:
    """Mean distance between the deterministic actions (before the env's clipping) of consecutive
    :data:`SWEEP` states: what the temporal term penalises."""
    with th.no_grad():
        actions = model.policy._predict(SWEEP, deterministic=True)
    return float(actions.diff(dim=0).norm(dim=-1).mean())


def _ppo(caps: CAPS):
    env = DummyVecEnv([lambda: SymmetricLaneEnv(KEYS)])
    kwargs = {"policy_kwargs": policy_kwargs(), "seed": 0, "learning_rate": 1e-3, **TINY, "n_epochs": 5}
    return MirrorPPO("MultiInputPolicy", env, caps=caps, **kwargs)


def _vl_safe(caps: CAPS):
    env = make_vec_env(lambda: SafetyInfo(SymmetricLaneEnv(KEYS)), n_envs=1, seed=0)
    kwargs = {"policy_kwargs": policy_kwargs(), "seed": 0, "learning_rate": 1e-3, **TINY, "n_epochs": 5}
    return VLSafePPO(CostCriticPolicy, env, caps=caps, device="cpu", **kwargs)


def _ddpg(caps: CAPS):
    env = make_vec_env(lambda: SymmetricLaneEnv(KEYS), n_envs=1, seed=0)
    return PixelDDPG(
        CriticEncoderPolicy,
        env,
        learning_rate=1e-3,
        buffer_size=1000,
        learning_starts=64,
        batch_size=16,
        train_freq=4,
        replay_buffer_class=NStepDictReplayBuffer,
        policy_kwargs={"features_extractor_class": FusedExtractor, "net_arch": [64, 64]},
        seed=0,
        device="cpu",
        pre_tanh_penalty=0.01,
        caps=caps,
    )


@pytest.mark.parametrize("build, steps", [(_ppo, 256), (_vl_safe, 512), (_ddpg, 464)], ids=["ppo", "vl-safe", "ddpg"])
def test_the_temporal_term_makes_the_actions_of_consecutive_states_closer(build, steps):
    # From a nearly flat policy (SB3's small initial heads) these steps make the action 50-300 times as
    # sensitive to the offset without CAPS (seeds 0-3, 0.016-0.058 per 0.05 of offset); with lambda_T = 1
    # it stays 4-100 times closer to flat than that (DDPG: 100 gradient steps).
    jumps = {weight: _action_jumps(build(CAPS(temporal=weight)).learn(total_timesteps=steps)) for weight in (0.0, 1.0)}
    assert jumps[1.0] < 0.5 * jumps[0.0], jumps


def test_ddpg_pairs_each_transition_with_its_own_next_step():
    space, action_space = spaces.Dict({"x": spaces.Box(-10, 10, (1,), np.float32)}), spaces.Box(-1, 1, (1,))
    buffer = NStepDictReplayBuffer(10, space, action_space, n_steps=3, gamma=0.5, step_pairs=True)
    for t, done in enumerate([0, 0, 1, 0, 0]):  # the episode ends at step 2
        buffer.add(
            {"x": np.array([[t]], np.float32)},
            {"x": np.array([[t + 0.5]], np.float32)},
            np.array([[0.0]], np.float32),
            np.array([1.0], np.float32),
            np.array([done], np.float32),
            [{"TimeLimit.truncated": False}],
        )
    sample = buffer._get_samples(np.array([0, 1, 2, 3]))
    assert sample.next_observations["x"].flatten().tolist() == [2.5, 2.5, 2.5, 4.5]  # the 3-step target's
    assert sample.step_next_observations["x"].flatten().tolist() == [0.5, 1.5, 2.5, 3.5]
    assert sample.step_ends.tolist() == [0, 0, 1, 0]
    model = _ddpg(CAPS(temporal=0.1))
    assert model.replay_buffer.step_pairs and not _ddpg(CAPS(spatial=0.1)).replay_buffer.step_pairs


def test_every_learner_has_the_same_caps_settings():
    for settings in (PPOSettings, VLSafeSettings, DDPGSettings):
        defaults = settings()
        assert {key: getattr(defaults, key) for key in CAPS_SETTINGS} == {
            "caps_temporal": 0.0,
            "caps_spatial": 0.0,
            "caps_spatial_sigma": 0.05,
        }
    assert all(
        method.settings is None or set(CAPS_SETTINGS) <= set(method.settings.model_fields)
        for method in METHODS.values()
    )
    with pytest.raises(ValueError, match="set them to 0"):
        DDPGSettings(encoder="separate", pre_tanh_penalty=0.0, caps_spatial=0.1)


def test_methods_verbose_describes_each_caps_setting(capsys):
    assert main(["methods", "--verbose"]) == 0
    out = capsys.readouterr().out
    for key in CAPS_SETTINGS:
        lines = [line.strip() for line in out.splitlines() if line.strip().startswith(f"{key}=")]
        assert len(lines) == sum(m.settings is not None for m in METHODS.values()) and "CAPS" in lines[0]


@pytest.mark.parametrize(
    "pair, needle",
    [
        ("caps_temporal=-0.1", "lkbench run: --set caps_temporal: -0.1 is out of range (allowed: >= 0)"),
        ("caps_spatial=-1", "lkbench run: --set caps_spatial: -1 is out of range (allowed: >= 0)"),
        ("caps_spatial_sigma=0", "lkbench run: --set caps_spatial_sigma: 0 is out of range (allowed: > 0)"),
    ],
)
def test_a_bad_caps_setting_is_one_line_and_exit_2(tmp_path, capsys, pair, needle):
    assert main(["run", "--method", "ppo-pid", "--seed", "0", "--set", pair, "--out", str(tmp_path / "run")]) == 2
    captured = capsys.readouterr()
    assert captured.err.strip() == needle and captured.out == ""


@pytest.mark.parametrize("build", [_ppo, _vl_safe], ids=["ppo", "vl-safe"])
def test_the_ppo_loss_takes_the_features_the_caps_forward_extracted(build, monkeypatch):
    """An update runs the extractor over each minibatch once, not twice, and learns what it learned when the
    PPO loss extracted the minibatch's features again (to float rounding: the rows are batched differently)."""

    def updated(reuse: bool):
        if not reuse:
            monkeypatch.setattr(PolicyCAPSLoss, "features_for", lambda self, observations: None)
        model = build(CAPS(temporal=0.5, spatial=0.5))
        rows = []
        model.policy.features_extractor.register_forward_hook(lambda module, args, out: rows.append(len(out)))
        model.learn(total_timesteps=32)  # one rollout and its update
        monkeypatch.undo()
        return model, sum(rows)

    (reused, reused_rows), (extracted, extracted_rows) = updated(reuse=True), updated(reuse=False)
    # Every epoch's minibatches cover the buffer (MirrorPPO's: the rollout and its mirror twins) once.
    buffer_rows = reused.rollout_buffer.buffer_size * reused.rollout_buffer.n_envs
    assert extracted_rows - reused_rows == reused._n_updates * buffer_rows
    extracted_weights = extracted.policy.state_dict()
    for name, value in reused.policy.state_dict().items():
        th.testing.assert_close(value, extracted_weights[name], rtol=0, atol=1e-6, msg=name)
