"""The fused extractor: branches per key set (the ablations), output width, image sizes, token input."""

import math

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from symmetric_env import SymmetricLaneEnv, observation_of

from baselines.extractor import FEATURES_DIM, FusedExtractor
from baselines.fuse_ppo import policy_kwargs

th.set_num_threads(1)

FULL = ("image", "lidar", "pid", "semantic", "semantic_mirror")


def space_of(keys, image_px: int = 24, semantic: spaces.Box | None = None) -> spaces.Dict:
    every = {
        "image": spaces.Box(0, 255, (3, image_px, image_px), dtype=np.uint8),
        "lidar": spaces.Box(0.0, 1.0, (8,), dtype=np.float32),
        "pid": spaces.Box(-1.0, 1.0, (1,), dtype=np.float32),
        "semantic": semantic or spaces.Box(0, 30521, (6,), dtype=np.int64),
        "semantic_mirror": semantic or spaces.Box(0, 30521, (6,), dtype=np.int64),
    }
    return spaces.Dict({key: every[key] for key in keys})


def sample_batch(space: spaces.Dict, n: int = 4) -> dict[str, th.Tensor]:
    """What the policy hands the extractor: float tensors, images scaled to [0, 1]."""
    space.seed(0)
    samples = [space.sample() for _ in range(n)]
    batch = {key: th.as_tensor(np.stack([s[key] for s in samples])).float() for key in space.spaces}
    if "image" in batch:
        batch["image"] /= 255.0
    return batch


@pytest.mark.parametrize(
    "keys, branches",
    [
        (FULL, ("image", "lidar", "pid", "semantic")),  # blip-fuseppo
        (("image", "lidar", "pid"), ("image", "lidar", "pid")),  # ppo-pid
        (("image", "lidar"), ("image", "lidar")),  # ppo
    ],
)
def test_branches_follow_the_keys_present_and_the_output_is_128_wide(keys, branches):
    space = space_of(keys)
    extractor = FusedExtractor(space)
    assert extractor.branches == branches
    assert extractor.features_dim == FEATURES_DIM == 128
    features = extractor(sample_batch(space))
    assert features.shape == (4, 128) and bool((features >= 0).all())


@pytest.mark.parametrize("image_px", [24, 96, 224])
def test_any_image_size_works(image_px):
    space = space_of(("image", "lidar"), image_px=image_px)
    extractor = FusedExtractor(space)
    cells = math.ceil(image_px / 8)
    assert extractor.fusion[0].in_features == 64 * cells * cells + 64
    assert extractor(sample_batch(space, n=2)).shape == (2, 128)


def test_token_branch_learns_an_embedding_of_the_whole_vocabulary():
    extractor = FusedExtractor(space_of(FULL))
    branch = extractor.extractors["semantic"]
    assert branch.embedding.num_embeddings == 30522 and branch.embedding.embedding_dim == 32
    assert branch.linear[1].in_features == 6 * 32 and branch.linear[1].out_features == 64
    assert extractor.fusion[0].in_features == 64 * 3 * 3 + 64 + 16 + 64


def test_float_semantic_embedding_gets_a_linear_branch():
    embedding = spaces.Box(-np.inf, np.inf, (12,), dtype=np.float32)
    space = space_of(FULL, semantic=embedding)
    extractor = FusedExtractor(space)
    assert isinstance(extractor.extractors["semantic"][0], th.nn.Linear)
    assert extractor.extractors["semantic"][0].in_features == 12
    assert extractor(sample_batch(space)).shape == (4, 128)


def test_semantic_mirror_is_ignored():
    space = space_of(FULL)
    extractor = FusedExtractor(space)
    batch = sample_batch(space)
    changed = {**batch, "semantic_mirror": th.zeros_like(batch["semantic_mirror"])}
    assert th.equal(extractor(batch), extractor(changed))


def test_unknown_keys_are_refused_unless_ignored():
    space = spaces.Dict({**space_of(("image", "lidar")).spaces, "speed": spaces.Box(0, 1, (1,), dtype=np.float32)})
    with pytest.raises(ValueError, match=r"no branch for observation keys \['speed'\]"):
        FusedExtractor(space)
    assert FusedExtractor(space, ignored_keys=("speed",)).branches == ("image", "lidar")
    with pytest.raises(ValueError, match="none of the keys"):
        FusedExtractor(space_of(("semantic_mirror",)))
    with pytest.raises(ValueError, match="'lidar' must be a 1-D Box"):
        FusedExtractor(spaces.Dict({"lidar": spaces.Box(0, 1, (2, 4), dtype=np.float32)}))


def test_multi_input_policy_feeds_integer_tokens_through_the_embedding():
    env = SymmetricLaneEnv(FULL)
    model = PPO("MultiInputPolicy", env, policy_kwargs=policy_kwargs(), n_steps=16, batch_size=8, seed=0)
    assert model.policy.features_extractor.branches == ("image", "lidar", "pid", "semantic")
    assert [
        layer.out_features for layer in model.policy.mlp_extractor.policy_net if hasattr(layer, "out_features")
    ] == [64, 64]
    assert [layer.out_features for layer in model.policy.mlp_extractor.value_net if hasattr(layer, "out_features")] == [
        64,
        64,
    ]
    action, _ = model.predict(observation_of(0.2), deterministic=True)
    assert action.shape == (2,)
