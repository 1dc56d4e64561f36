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

import math
from typing import Any

import torch
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from supply_env.envs.layouts import STEP_COUPLING, STEP_ELAPSED, STEP_LLOYD

from .config import RESIDUAL_GAIN_BINS_MAX, RESIDUAL_GAIN_NOISE_MAX
from .set_policy import SetFeaturesExtractor

__all__ = ["ResidualActorCriticPolicy", "GAIN_SCALE", "GainNoiseGaussian", "clock_basis"]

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


class GainNoiseGaussian(Distribution):
    """The action's Gaussian when the gains explore too: ``a = (1 + alpha + e_a) lloyd + (beta +
    e_b) coupling + r + e``, with ``e_a ~ N(0, s_a^2)``, ``e_b ~ N(0, s_b^2)`` and ``e ~ N(0,
    diag(s^2))`` independent, is Gaussian with the mean of the noiseless action and the
    covariance ``diag(s^2) + s_a^2 lloyd lloyd^T + s_b^2 coupling coupling^T`` (2 x 2 per robot).

    Why: with noise on the action alone, the gains learn from its component along the two steps,
    which is small once the robots have settled (the steps are short, the noise is not: a wider
    noise costs Lloyd's precision). Noise on the gains explores along the steps in proportion to
    their length, so a gain's score is ``e_b / s_b^2`` whatever the step's length.
    """

    distribution: torch.distributions.MultivariateNormal

    def proba_distribution_net(self, *args: Any, **kwargs: Any) -> nn.Module:
        raise NotImplementedError("GainNoiseGaussian is built by ResidualActorCriticPolicy")

    def proba_distribution(  # pyright: ignore[reportIncompatibleMethodOverride]
        self, mean: torch.Tensor, covariance: torch.Tensor
    ) -> GainNoiseGaussian:
        self.distribution = torch.distributions.MultivariateNormal(mean, scale_tril=torch.linalg.cholesky(covariance))
        return self

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        return self.distribution.log_prob(actions)

    def entropy(self) -> torch.Tensor:
        return self.distribution.entropy()

    def sample(self) -> torch.Tensor:
        return self.distribution.rsample()

    def mode(self) -> torch.Tensor:
        return self.distribution.mean

    def actions_from_params(self, *args: Any, deterministic: bool = False, **kwargs: Any) -> torch.Tensor:
        self.proba_distribution(*args, **kwargs)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(self, *args: Any, **kwargs: Any) -> tuple[torch.Tensor, torch.Tensor]:
        actions = self.actions_from_params(*args, **kwargs)
        return actions, self.log_prob(actions)


class ResidualActorCriticPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` whose Gaussian mean is ``(1 + alpha) lloyd + beta coupling + r``
    (module docstring), ``(alpha, beta) = gain_scale (gain_net(latent) + schedule(clock))``,
    ``r = action_net(latent)``.

    Takes ``ActorCriticPolicy``'s arguments and two options, whose defaults give the layout of
    ``any-team``'s first model:

    * ``gain_bins``: 0 (no schedule) or the number >= 2 of `clock_basis` functions of a learned
      schedule, a linear read-out of the clock alone added to the gains, so that the early and
      the late part of an episode each train their own column;
    * ``gain_noise``: 0 (the noise is on the action only) or the initial standard deviation of
      a learned noise on the gains too (`GainNoiseGaussian`).

    Both are bounded (`training.config.RESIDUAL_GAIN_BINS_MAX`, ``RESIDUAL_GAIN_NOISE_MAX``),
    as a model file's entries are inputs. docs/training.md ("Exploring the gains") measures
    them: the schedule alone does not move, the noise makes the gains learn.
    The features extractor must be a `SetFeaturesExtractor` on a layout with the step block, and
    the action space a Box of 2.
    """

    def __init__(self, *args: Any, gain_bins: int = 0, gain_noise: float = 0.0, **kwargs: Any) -> None:
        if type(gain_bins) is not int or gain_bins == 1 or not 0 <= gain_bins <= RESIDUAL_GAIN_BINS_MAX:
            raise ValueError(
                f"ResidualActorCriticPolicy: gain_bins must be 0 or an int in [2, {RESIDUAL_GAIN_BINS_MAX}], "
                f"got {gain_bins!r}"
            )
        if type(gain_noise) is not float or not 0.0 <= gain_noise <= RESIDUAL_GAIN_NOISE_MAX:
            raise ValueError(
                f"ResidualActorCriticPolicy: gain_noise must be a float in [0, {RESIDUAL_GAIN_NOISE_MAX:g}], "
                f"got {gain_noise!r}"
            )
        self.gain_bins = gain_bins
        self.gain_noise = gain_noise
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
        return super()._get_constructor_parameters() | {"gain_bins": self.gain_bins, "gain_noise": self.gain_noise}

    def _build(self, lr_schedule: Any) -> None:
        """SB3's networks, the gains' read-out, both read-outs at zero (the untrained policy is
        Lloyd's), and the optimiser over all of them."""
        super()._build(lr_schedule)
        assert isinstance(self.action_net, nn.Linear)
        self.gain_net = nn.Linear(self.action_net.in_features, 2)  # (alpha, beta) / gain_scale
        self.register_buffer("gain_scale", torch.tensor(GAIN_SCALE))
        if self.gain_bins:
            self.schedule = nn.Linear(self.gain_bins, 2, bias=False)  # the gains at each basis centre
        self.zero_read_outs()
        if self.gain_noise:  # log standard deviations of the gains' noise (alpha, beta)
            self.gain_log_std = nn.Parameter(torch.full((2,), math.log(self.gain_noise)))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # pyright: ignore[reportCallIssue]

    def zero_read_outs(self) -> None:
        """Set the read-outs (``r``, the gains and their schedule) to zero: the policy then acts as
        Lloyd's controller, whatever its features extractor and latent networks hold."""
        layers = [self.action_net, self.gain_net] + ([self.schedule] if self.gain_bins else [])
        with torch.no_grad():
            for layer in layers:
                nn.init.zeros_(layer.weight)
                if layer.bias is not None:
                    nn.init.zeros_(layer.bias)

    def _distribution(self, latent_pi: torch.Tensor, obs: torch.Tensor) -> Distribution:
        gains = self.gain_net(latent_pi)
        if self.gain_bins:
            gains = gains + self.schedule(clock_basis(obs[:, self.clock_index].to(latent_pi.dtype), self.gain_bins))
        gains = self.gain_scale * gains
        lloyd = obs[:, self.lloyd_slice].to(latent_pi.dtype)
        coupling = obs[:, self.coupling_slice].to(latent_pi.dtype)
        mean = (1.0 + gains[:, :1]) * lloyd + gains[:, 1:] * coupling + self.action_net(latent_pi)
        if self.gain_noise:
            gain_var = torch.exp(2.0 * self.gain_log_std)
            covariance = (
                torch.diag_embed(torch.exp(2.0 * self.log_std).expand_as(mean))
                + gain_var[0] * lloyd[:, :, None] * lloyd[:, None, :]
                + gain_var[1] * coupling[:, :, None] * coupling[:, None, :]
            )
            return GainNoiseGaussian().proba_distribution(mean, covariance)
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
