"""A policy that learns a correction to Lloyd's step: residual reinforcement learning.

`ResidualActorCriticPolicy` is SB3's ``ActorCriticPolicy`` with one change, the mean action:

    mean = (1 + alpha) lloyd + beta coupling + r,

with ``lloyd`` and ``coupling`` the observation's two step vectors
(`supply_env.envs.layouts.STEP_LLOYD`, ``STEP_COUPLING``: the step to the centroid of the
robot's own cells, and the rest of the local descent direction of J), and ``(alpha, beta)``
(the gains) and ``r`` (a free correction) linear read-outs of the actor's latent. Both
read-outs start at zero, so before any update the deterministic policy is Lloyd's controller
and PPO learns only what improves on it (residual RL: Johannink et al. 2019, "Residual
Reinforcement Learning for Robot Control"; Silver et al. 2018, "Residual Policy Learning").
The gains let the network blend the two directions by the state and the episode's clock
(``alpha = -0.8, beta = 0.2`` is the local descent of J at gain 2/s on the paper's
``dt = 0.1``). Nothing is imitated: no loss pulls the output towards a teacher, and the learned
part may undo Lloyd's step entirely. Every input is local, so the policy stays decentralised.

It reads the observation of the step-feature layout (``step_features=True``) through
`training.set_policy.SetFeaturesExtractor`, and the raw observation (no observation
normalisation: the step must stay in action units).
"""

from __future__ import annotations

from typing import Any

import torch
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from supply_env.envs.layouts import STEP_COUPLING, STEP_ELAPSED, STEP_LLOYD

from .set_policy import SetFeaturesExtractor

__all__ = ["ResidualActorCriticPolicy", "GAIN_SCALE", "clock_basis"]

GAIN_SCALE = 10.0
"""Factor on the gains' read-out. Adam moves each weight by about the learning rate per step
whatever its gradient's size, so the factor is the gains' own learning rate: unscaled, 300k
timesteps of ppo_set_residual.yml moved beta from 0 to 0.04, where the descent needs ~0.2.
Saved in the weights (the ``gain_scale`` buffer), so a model acts with the factor it learned with."""


def clock_basis(clock: torch.Tensor, bins: int) -> torch.Tensor:
    """(B, bins) hat functions of the episode's clock (B,) in [0, 1], centred on ``k / (bins - 1)``:
    they sum to 1, and a linear read-out of them is the piecewise-linear interpolation of its
    ``bins`` columns, so each column is the gains at one moment of the episode."""
    centres = torch.linspace(0.0, 1.0, bins, dtype=clock.dtype, device=clock.device)
    return torch.clamp(1.0 - (bins - 1) * torch.abs(clock.clamp(0.0, 1.0)[:, None] - centres), min=0.0)


class ResidualActorCriticPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` whose Gaussian mean is ``(1 + alpha) lloyd + beta coupling + r``
    (module docstring), ``(alpha, beta) = gain_scale (gain_net(latent) + schedule(clock))``,
    ``r = action_net(latent)``.

    Takes ``ActorCriticPolicy``'s arguments and ``gain_bins``: 0 (no schedule, the layout of
    ``any-team``'s first model) or the number >= 2 of `clock_basis` functions of the schedule, a
    linear read-out of the clock alone. Why a schedule beside the latent: the gains that help
    change sign over an episode (Lloyd's step while the cells move, the coupling once they have
    settled, docs/training.md), and a read-out of the latent sees the clock only through the
    trained layers, so its bias takes the early and the late gradients at once, and they
    cancel; each column of the schedule takes only its own part of the episode's.
    The features extractor must be a `SetFeaturesExtractor` on a layout with the step block, and
    the action space a Box of 2.
    """

    def __init__(self, *args: Any, gain_bins: int = 0, **kwargs: Any) -> None:
        if type(gain_bins) is not int or gain_bins == 1 or gain_bins < 0:
            raise ValueError(f"ResidualActorCriticPolicy: gain_bins must be 0 or an int >= 2, got {gain_bins!r}")
        self.gain_bins = gain_bins
        super().__init__(*args, **kwargs)
        extractor = self.pi_features_extractor
        if not isinstance(extractor, SetFeaturesExtractor) or not extractor.layout.step_features:
            raise ValueError("ResidualActorCriticPolicy needs a SetFeaturesExtractor with step_features=True")
        if not isinstance(self.action_dist, DiagGaussianDistribution) or self.action_space.shape != (2,):
            raise ValueError(
                f"ResidualActorCriticPolicy needs a Box action space of shape (2,), got {self.action_space}"
            )
        start = extractor.layout.steps_start
        self.lloyd_slice = slice(start + STEP_LLOYD.start, start + STEP_LLOYD.stop)
        self.coupling_slice = slice(start + STEP_COUPLING.start, start + STEP_COUPLING.stop)
        self.clock_index = start + STEP_ELAPSED

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return super()._get_constructor_parameters() | {"gain_bins": self.gain_bins}

    def _build(self, lr_schedule: Any) -> None:
        """SB3's networks, the gains' read-out, both read-outs at zero (the untrained policy is
        Lloyd's), and the optimiser over all of them."""
        super()._build(lr_schedule)
        assert isinstance(self.action_net, nn.Linear)
        self.gain_net = nn.Linear(self.action_net.in_features, 2)  # (alpha, beta) / gain_scale
        self.register_buffer("gain_scale", torch.tensor(GAIN_SCALE))
        layers: list[nn.Linear] = [self.action_net, self.gain_net]
        if self.gain_bins:
            self.schedule = nn.Linear(self.gain_bins, 2, bias=False)  # the gains at each basis centre
            layers.append(self.schedule)
        for layer in layers:
            nn.init.zeros_(layer.weight)
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # pyright: ignore[reportCallIssue]

    def _distribution(self, latent_pi: torch.Tensor, obs: torch.Tensor) -> Distribution:
        gains = self.gain_net(latent_pi)
        if self.gain_bins:
            gains = gains + self.schedule(clock_basis(obs[:, self.clock_index].to(latent_pi.dtype), self.gain_bins))
        gains = self.gain_scale * gains
        lloyd = obs[:, self.lloyd_slice].to(latent_pi.dtype)
        coupling = obs[:, self.coupling_slice].to(latent_pi.dtype)
        mean = (1.0 + gains[:, :1]) * lloyd + gains[:, 1:] * coupling + self.action_net(latent_pi)
        assert isinstance(self.action_dist, DiagGaussianDistribution)
        return self.action_dist.proba_distribution(mean, self.log_std)

    def _latents(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.extract_features(obs)
        if self.share_features_extractor:
            return self.mlp_extractor(features)
        pi_features, vf_features = features
        return self.mlp_extractor.forward_actor(pi_features), self.mlp_extractor.forward_critic(vf_features)

    def forward(
        self, obs: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        latent_pi, latent_vf = self._latents(obs)
        distribution = self._distribution(latent_pi, obs)
        actions = distribution.get_actions(deterministic=deterministic)
        log_prob = distribution.log_prob(actions)
        return actions.reshape((-1, *self.action_space.shape)), self.value_net(latent_vf), log_prob  # pyright: ignore

    def evaluate_actions(  # pyright: ignore[reportIncompatibleMethodOverride]
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        latent_pi, latent_vf = self._latents(obs)
        distribution = self._distribution(latent_pi, obs)
        return self.value_net(latent_vf), distribution.log_prob(actions), distribution.entropy()

    def get_distribution(self, obs: torch.Tensor) -> Distribution:  # pyright: ignore[reportIncompatibleMethodOverride]
        features = super(ActorCriticPolicy, self).extract_features(obs, self.pi_features_extractor)
        return self._distribution(self.mlp_extractor.forward_actor(features), obs)
