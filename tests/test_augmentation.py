"""Exact left-right mirroring: identities, equivariance on a symmetric env, numpy and torch."""

import numpy as np
import pytest
import torch as th
from symmetric_env import observation_of

from baselines.augmentation import mirror_action, mirror_observation

th.set_num_threads(1)


def random_batch(n: int = 5, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    pid = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    pid[0, 0] = -0.0  # signed zeros must survive too
    return {
        "image": rng.integers(0, 256, (n, 3, 24, 20), dtype=np.uint8),
        "lidar": rng.uniform(0, 1, (n, 7)).astype(np.float32),
        "pid": pid,
        "semantic": rng.integers(0, 30522, (n, 6)),
        "semantic_mirror": rng.integers(0, 30522, (n, 6)),
        "speed": rng.uniform(0, 1, (n, 1)).astype(np.float32),
    }


def assert_bitwise_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        x, y = (np.asarray(a[key]), np.asarray(b[key]))
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert x.tobytes() == y.tobytes(), key


@pytest.mark.parametrize("to_torch", [False, True])
def test_mirroring_twice_is_the_identity_bitwise(to_torch):
    batch = random_batch()
    obs = {k: th.as_tensor(v) for k, v in batch.items()} if to_torch else batch
    twice = mirror_observation(mirror_observation(obs, batch=True), batch=True)
    assert all(isinstance(v, th.Tensor) == to_torch for v in twice.values())
    assert_bitwise_equal({k: np.asarray(v) for k, v in twice.items()}, batch)
    single = {k: v[1] for k, v in obs.items()}
    assert_bitwise_equal(mirror_observation(mirror_observation(single, batch=False), batch=False), single)


def test_each_key_is_reflected_as_documented():
    obs = random_batch()
    mirrored = mirror_observation(obs, batch=True)
    np.testing.assert_array_equal(mirrored["image"], obs["image"][..., ::-1])  # width = last axis
    np.testing.assert_array_equal(mirrored["image"][:, :, :, 0], obs["image"][:, :, :, -1])
    np.testing.assert_array_equal(mirrored["lidar"][:, 0], obs["lidar"][:, -1])  # left beam <-> right beam
    np.testing.assert_array_equal(mirrored["pid"], -obs["pid"])
    np.testing.assert_array_equal(mirrored["semantic"], obs["semantic_mirror"])
    np.testing.assert_array_equal(mirrored["semantic_mirror"], obs["semantic"])
    assert mirrored["speed"] is obs["speed"]  # other keys pass through unchanged
    assert mirrored["image"].flags["C_CONTIGUOUS"] and not np.shares_memory(mirrored["image"], obs["image"])


def test_a_symmetric_observation_mirrors_to_itself():
    centred = observation_of(0.0)
    mirrored = mirror_observation(centred, batch=False)
    for key in centred:
        np.testing.assert_array_equal(mirrored[key], centred[key], err_msg=key)  # pid: -0.0 == 0.0


@pytest.mark.parametrize("x", [0.37, -0.81, 0.05, 1.4])
def test_the_mirror_of_a_state_observes_the_mirrored_state_exactly(x):
    assert_bitwise_equal(mirror_observation(observation_of(x), batch=False), observation_of(-x))


@pytest.mark.parametrize("to_torch", [False, True])
def test_steering_is_negated_and_speed_kept(to_torch):
    actions = np.array([[0.3, -0.7], [-1.0, 0.2], [0.0, 1.0]], dtype=np.float32)
    a = th.as_tensor(actions) if to_torch else actions
    mirrored = mirror_action(a)
    np.testing.assert_array_equal(np.asarray(mirrored)[:, 0], -actions[:, 0])
    np.testing.assert_array_equal(np.asarray(mirrored)[:, 1], actions[:, 1])
    assert np.asarray(mirror_action(mirrored)).tobytes() == actions.tobytes()
    np.testing.assert_array_equal(np.asarray(a), actions)  # the input is left alone


def test_semantic_without_its_mirror_is_refused():
    obs = {k: v for k, v in random_batch().items() if k != "semantic_mirror"}
    with pytest.raises(ValueError, match="no 'semantic_mirror'"):
        mirror_observation(obs, batch=True)


def test_a_wrong_layout_is_refused():
    with pytest.raises(ValueError, match=r"'image' has shape \(3, 24, 20\), expected \(N, C, H, W\) with batch=True"):
        mirror_observation({"image": np.zeros((3, 24, 20), np.uint8)}, batch=True)
    with pytest.raises(ValueError, match=r"expected \(B,\) with batch=False"):
        mirror_observation({"lidar": np.zeros((2, 8), np.float32)}, batch=False)
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 2\)"):
        mirror_action(np.zeros((4, 3), np.float32))


@pytest.mark.parametrize("to_torch", [False, True])
def test_the_pid_features_speed_offset_is_not_mirrored(to_torch):
    pid = np.array([[0.4, -0.25], [-0.0, 0.5]], dtype=np.float32)  # correction, speed offset
    obs = {"pid": th.as_tensor(pid) if to_torch else pid}
    mirrored = np.asarray(mirror_observation(obs, batch=True)["pid"])
    np.testing.assert_array_equal(mirrored[:, 0], -pid[:, 0])
    np.testing.assert_array_equal(mirrored[:, 1], pid[:, 1])
    twice = mirror_observation(mirror_observation(obs, batch=True), batch=True)["pid"]
    assert np.asarray(twice).tobytes() == pid.tobytes()
