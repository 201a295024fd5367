"""CAPS (Mysore et al., ICRA 2021, "Regularizing action policies for smooth control with reinforcement
learning"): two terms that every built-in learner can add to its policy loss so that its action does not jump.

- temporal: ``lambda_T * D(pi(s_t), pi(s_t+1))`` over consecutive states of one episode;
- spatial: ``lambda_S * D(pi(s), pi(s~))`` with ``s~ ~ N(s, sigma^2)``, a state drawn near ``s``.

``D`` is the Euclidean distance between two actions (not squared, as in the paper), averaged over the
batch, and ``pi`` the deterministic action in the normalised action space: the Gaussian's mean for the
PPO family and VL-SAFE, the actor's tanh output for DDPG. The settings ``caps_temporal``, ``caps_spatial``
and ``caps_spatial_sigma`` (:class:`~baselines.registry.CAPSSettings`) are the same for every learner; with
both weights 0 (the default) no term is computed and no random number drawn: the update is what it was.

``sigma`` is in the units the feature extractor reads: the camera image as floats in [0, 1]
(stable-baselines3 divides the stored uint8 by 255 before the CNN, so the stored value gets
``255 sigma``), the LiDAR as a fraction of its range in [0, 1], the PID feature as a fraction of its clip
in [-1, 1], a float semantic embedding as it is. Token ids are not perturbed (a neighbour of a token is
no nearby caption). The noisy state is clipped to the observation space's bounds, as the sensors would.

The PPO family's update is stable-baselines3's own ``train()``, not a copy: while it runs, a
:class:`CAPSRolloutBuffer` hands out minibatches whose advantages carry the minibatch's CAPS loss in
their backward (:func:`attach_loss`), so the PPO loss's ``backward()`` adds the CAPS gradient before the
gradient is clipped and the step taken, exactly as if the term were added to the loss there; the PPO loss
takes the features of the minibatch's states from the CAPS forward rather than extracting them again.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, NamedTuple, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import DictRolloutBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from baselines.registry import CAPSSettings

__all__ = [
    "CAPS",
    "NO_CAPS",
    "CAPSLoss",
    "CAPSLog",
    "CAPSRolloutBuffer",
    "PolicyCAPSLoss",
    "action_distance",
    "attach_loss",
    "caps_minibatches",
    "next_rows",
]

TensorDict = dict[str, th.Tensor]

IMAGE_SCALE = 255.0
"""What stable-baselines3 divides a uint8 image by before the extractor: the image's noise is ``sigma`` of it."""


def action_distance(actions: th.Tensor, other: th.Tensor) -> th.Tensor:
    """Mean Euclidean distance between the rows of two ``(N, action_dim)`` batches (0 for N = 0).

    :param actions: one batch of actions.
    :param other: the actions to compare them with, row for row.
    """
    if len(actions) == 0:
        return actions.new_zeros(())
    return th.linalg.vector_norm(actions - other, dim=-1).mean()


class CAPSLoss(NamedTuple):
    """One batch's CAPS terms.

    :param total: ``lambda_T * temporal + lambda_S * spatial``: what the policy loss adds.
    :param temporal: mean distance between the actions of consecutive states (None: the term is off).
    :param spatial: mean distance between the actions of the states and of their noisy copies (None: off).
    """

    total: th.Tensor
    temporal: th.Tensor | None
    spatial: th.Tensor | None


@dataclass(frozen=True)
class CAPS:
    """One learner's CAPS terms (the module docstring says what they are).

    :param temporal: lambda_T, the temporal term's weight (0: off).
    :param spatial: lambda_S, the spatial term's weight (0: off).
    :param spatial_sigma: standard deviation of the noise that draws ``s~``, in the extractor's units.
    """

    temporal: float = 0.0
    spatial: float = 0.0
    spatial_sigma: float = 0.05

    def __post_init__(self) -> None:
        if self.temporal < 0 or self.spatial < 0 or self.spatial_sigma <= 0:
            raise ValueError(f"{self}: the weights must be >= 0 and spatial_sigma > 0")

    @classmethod
    def from_settings(cls, settings: CAPSSettings) -> CAPS:
        """The terms a learner's settings ask for (``caps_temporal``, ``caps_spatial``, ``caps_spatial_sigma``)."""
        return cls(settings.caps_temporal, settings.caps_spatial, settings.caps_spatial_sigma)

    @property
    def active(self) -> bool:
        """Whether either term is on."""
        return self.temporal > 0 or self.spatial > 0

    def perturbed(self, observations: TensorDict, space: spaces.Dict) -> TensorDict:
        """``s~`` of each state: Gaussian noise of ``spatial_sigma`` (in the extractor's units) on every
        continuous input, clipped to ``space``'s bounds; integer inputs (token ids) as they are.

        :param observations: a batch as a policy reads it (before stable-baselines3's preprocessing).
        :param space: the observation space.
        """
        noisy = {}
        for key, value in observations.items():
            box = space[key]
            image = is_image_space(box)
            if not isinstance(box, spaces.Box) or not (image or np.issubdtype(box.dtype, np.floating)):
                noisy[key] = value
                continue
            value = value.float()
            sigma = self.spatial_sigma * (IMAGE_SCALE if image else 1.0)
            low, high = (th.as_tensor(bound, dtype=value.dtype, device=value.device) for bound in (box.low, box.high))
            noisy[key] = th.clamp(value + sigma * th.randn_like(value), low, high)
        return noisy

    def compared_states(
        self, observations: TensorDict, next_observations: TensorDict | None, space: spaces.Dict
    ) -> TensorDict:
        """The states whose actions the terms compare with those of ``observations``, stacked along the batch:
        ``next_observations`` (the next states of the rows that have one, in order) when the temporal term is
        on, then the noisy copy of every state when the spatial term is on; floats, as any input of an SB3 policy.

        :param observations: the batch's states.
        :param next_observations: the next states of its paired rows (:meth:`loss`'s ``paired``); only read
            when the temporal term is on.
        :param space: the observation space.
        """
        parts: list[TensorDict] = []
        if self.temporal:
            if next_observations is None:
                raise ValueError("CAPS: the temporal term needs the next states")
            parts.append(next_observations)
        if self.spatial:
            parts.append(self.perturbed(observations, space))
        return {key: th.cat([part[key].float() for part in parts]) for key in observations}

    def loss(self, actions: th.Tensor, paired: th.Tensor, compared_actions: th.Tensor) -> CAPSLoss:
        """The terms of one batch.

        :param actions: ``(N, action_dim)`` pi of the batch's states.
        :param paired: ``(N,)`` bool: the states whose next state is in :meth:`compared_states`.
        :param compared_actions: pi of :meth:`compared_states`, in its order.
        """
        pairs = int(paired.sum()) if self.temporal else 0
        temporal = action_distance(actions[paired], compared_actions[:pairs]) if self.temporal else None
        spatial = action_distance(actions, compared_actions[pairs:]) if self.spatial else None
        total = actions.new_zeros(())
        if temporal is not None:
            total = total + self.temporal * temporal
        if spatial is not None:
            total = total + self.spatial * spatial
        return CAPSLoss(total, temporal, spatial)


NO_CAPS = CAPS()
"""Both terms off: every learner's default."""


@dataclass
class CAPSLog:
    """The CAPS terms of one update, logged as ``train/caps_temporal_loss`` and ``train/caps_spatial_loss``:
    the mean distances before their weights, as stable-baselines3 logs ``value_loss`` before ``vf_coef``."""

    temporal: list[float] = field(default_factory=list)
    spatial: list[float] = field(default_factory=list)

    def add(self, loss: CAPSLoss) -> None:
        """Keep one batch's terms (those that are on)."""
        for values, term in ((self.temporal, loss.temporal), (self.spatial, loss.spatial)):
            if term is not None:
                values.append(term.item())

    def record(self, logger: Logger) -> None:
        """Log the mean of each term that is on."""
        for name, values in (("temporal", self.temporal), ("spatial", self.spatial)):
            if values:
                logger.record(f"train/caps_{name}_loss", float(np.mean(values)))


class _CarryLoss(th.autograd.Function):
    """The identity on ``carrier``, whose backward gives ``loss`` a gradient of 1: a loss that uses the
    carrier then backpropagates ``loss`` too, as if ``loss`` were added to it (``loss`` enters no value)."""

    @staticmethod
    def forward(ctx: Any, carrier: th.Tensor, loss: th.Tensor) -> th.Tensor:
        ctx.loss_dtype = loss.dtype
        return carrier.clone()

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> tuple[th.Tensor | None, th.Tensor]:
        carrier_grad = grad if ctx.needs_input_grad[0] else None
        return carrier_grad, th.ones((), dtype=ctx.loss_dtype, device=grad.device)


def attach_loss(carrier: th.Tensor, loss: th.Tensor) -> th.Tensor:
    """``carrier``'s values, carrying the scalar ``loss`` into the backward of whatever loss uses them.

    The backward of a loss ``L`` computed from the returned tensor gives ``loss``'s parameters the gradient of
    ``L + loss`` (once per backward, however often ``L`` uses the tensor); ``L``'s value is unchanged.

    :param carrier: a tensor that the loss to carry ``loss`` in is computed from.
    :param loss: a scalar with a gradient.
    """
    return _CarryLoss.apply(carrier, loss)


def next_rows(episode_starts: np.ndarray, segment_steps: int) -> np.ndarray:
    """For each row of a rollout buffer flattened as stable-baselines3 flattens it (env by env: row
    ``env * steps + t``), the row of the same env's next step, or -1 where the buffer has none: the step
    ended its episode (the next row starts another) or is the last of a segment of ``segment_steps`` steps
    (the rollout's last step, whose next state the buffer does not hold; with mirror twins, each half's).

    :param episode_starts: ``(steps, n_envs)``, 1 where a step starts an episode.
    :param segment_steps: the steps of one uninterrupted stretch of an env's rows.
    """
    steps, n_envs = episode_starts.shape
    continues = np.zeros((steps, n_envs), dtype=bool)
    continues[:-1] = episode_starts[1:] == 0
    continues[segment_steps - 1 :: segment_steps] = False
    rows = np.arange(n_envs * steps).reshape(n_envs, steps).T  # (steps, n_envs): each step's flattened row
    return np.where(continues, rows + 1, -1).T.reshape(-1)


@dataclass
class PolicyCAPSLoss:
    """The CAPS loss of an actor-critic policy on a minibatch, ``pi`` its deterministic action (the mean).

    Its forward runs the feature extractor once over the minibatch's states and the states they are compared
    with, and keeps the features of the minibatch's own states, which the PPO loss's forward then takes
    (:meth:`features_for`) instead of running the extractor over them a second time: the same values and
    gradients, a quarter fewer rows through the CNN.

    :param caps: the terms.
    :param policy: the policy being trained.
    :param log: where each minibatch's terms are kept.
    """

    caps: CAPS
    policy: ActorCriticPolicy
    log: CAPSLog
    _kept: tuple[TensorDict, th.Tensor | tuple[th.Tensor, th.Tensor]] | None = field(
        default=None, init=False, repr=False
    )
    """The last minibatch's observations (the very object) and their features, until taken."""

    def __call__(self, observations: TensorDict, next_observations: TensorDict | None, paired: th.Tensor) -> th.Tensor:
        """The weighted terms of one minibatch (as :meth:`CAPS.compared_states` and :meth:`CAPS.loss` take them)."""
        space = cast(spaces.Dict, self.policy.observation_space)  # a CAPSRolloutBuffer's
        compared = self.caps.compared_states(observations, next_observations, space)
        states = {key: th.cat([observations[key].float(), compared[key]]) for key in observations}
        features = self.policy.extract_features(states)  # (actor's, critic's) when the extractor is not shared
        own = len(paired)
        if isinstance(features, tuple):
            actor_features, self._kept = features[0], (observations, (features[0][:own], features[1][:own]))
        else:
            actor_features, self._kept = features, (observations, features[:own])
        latent = self.policy.mlp_extractor.forward_actor(actor_features)
        means = self.policy._get_action_dist_from_latent(latent).mode()
        loss = self.caps.loss(means[:own], paired, means[own:])
        self.log.add(loss)
        return loss.total

    def features_for(self, observations: TensorDict) -> th.Tensor | tuple[th.Tensor, th.Tensor] | None:
        """The features of ``observations`` if they are the last minibatch's (the same object), once; else None.

        :param observations: the states a loss is about to extract features from.
        """
        kept, self._kept = self._kept, None
        return kept[1] if kept is not None and kept[0] is observations else None


class CAPSRolloutBuffer(DictRolloutBuffer):
    """stable-baselines3's ``DictRolloutBuffer``; while :attr:`caps_loss` is set (:func:`caps_minibatches`),
    each minibatch's advantages carry that loss of its states (:func:`attach_loss`), the next states of
    those that have one in the buffer (:func:`next_rows`) fetched for the temporal term."""

    caps_loss: PolicyCAPSLoss | None = None
    next_row: np.ndarray
    """Each flattened row's next row, or -1 (:func:`next_rows`), for the rollout being trained on."""

    @property
    def segment_steps(self) -> int:
        """The steps of one uninterrupted stretch of an env's rows: the whole rollout."""
        return self.buffer_size

    def get(self, batch_size: int | None = None) -> Generator[DictRolloutBufferSamples, None, None]:  # type: ignore[override]
        if self.caps_loss is not None and not self.generator_ready:
            self.next_row = next_rows(self.episode_starts, self.segment_steps)  # before get() flattens the rest
        return super().get(batch_size)

    def _get_samples(  # type: ignore[override]  # as stable-baselines3's own DictRolloutBuffer
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> DictRolloutBufferSamples:
        samples = super()._get_samples(batch_inds, env)
        if self.caps_loss is None:
            return samples
        rows = self.next_row[batch_inds]
        paired = rows >= 0
        next_observations = None
        if self.caps_loss.caps.temporal:
            next_observations = {key: self.to_torch(obs[rows[paired]]) for key, obs in self.observations.items()}
        loss = self.caps_loss(samples.observations, next_observations, th.as_tensor(paired, device=self.device))
        return samples._replace(advantages=attach_loss(samples.advantages, loss))


@contextmanager
def caps_minibatches(buffer: RolloutBuffer, policy: ActorCriticPolicy, caps: CAPS, logger: Logger) -> Iterator[None]:
    """Within the block (one PPO update over ``buffer``), the minibatches carry ``caps``'s loss of ``policy``,
    and the policy's ``extract_features`` hands the PPO loss the features the CAPS forward extracted of the
    same minibatch (:meth:`PolicyCAPSLoss.features_for`); after it, the terms' means are logged. Nothing
    changes while both terms are off.

    :param buffer: the rollout buffer the update reads (a :class:`CAPSRolloutBuffer` when a term is on).
    :param policy: the policy the update trains.
    :param caps: the terms.
    :param logger: the model's logger.
    """
    if not caps.active:
        yield
        return
    if not isinstance(buffer, CAPSRolloutBuffer):
        raise ValueError(f"CAPS in a PPO update needs a CAPSRolloutBuffer, got a {type(buffer).__name__}")
    log = CAPSLog()
    caps_loss = buffer.caps_loss = PolicyCAPSLoss(caps, policy, log)
    extract_features = policy.extract_features

    def kept_or_extracted(obs: TensorDict, features_extractor: Any = None) -> Any:
        kept = caps_loss.features_for(obs) if features_extractor is None else None
        return kept if kept is not None else extract_features(obs, features_extractor)

    policy.extract_features = kept_or_extracted  # type: ignore[method-assign,assignment]  # for this update only
    try:
        yield
    finally:
        buffer.caps_loss = None
        del policy.extract_features  # the class's again
    log.record(logger)
