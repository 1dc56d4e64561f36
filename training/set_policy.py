"""A permutation-invariant features extractor: one robot's observation read as sets of tokens.

`SetFeaturesExtractor` splits an observation of `supply_env.envs.layouts.ObservationLayout`
into the own block, the demand tokens and the neighbour tokens (the layout's offsets and the
module constants, no literal indices), encodes each token with one small network per kind,
and pools each set over its present tokens only: an attention read-out whose query is the own
embedding, and the mean. Padding slots are zeroed before anything reads them, so their
contents cannot change the output; reordering the tokens changes only the order of the sums.
The pooled features are concatenated for SB3's actor and critic heads (``TrainConfig.net_arch``);
PPO shares the one extractor and its weights across every robot slot, so one set of weights
serves every robot, every team size and every demand count of a layout.

The inputs are scaled by fixed rules instead of running statistics (VecNormalize keeps one
mean per observation entry, i.e. per slot, which would undo the invariance): positions are
normalised by the region already; quantities (supplies, demands) enter as ``log1p``, which
keeps 0 at 0 (eq. 5's partitions read ``s > 0``); the log10 cell mass and cost are divided by
`LOG10_SCALE` and the Voronoi neighbour count by the mean of a planar point set's, 6.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from supply_env.envs.layouts import (
    DEMAND_LOG_COST,
    DEMAND_LOG_MASS,
    DEMAND_MEMBER,
    DEMAND_NEIGHBOUR_COUNT,
    DEMAND_PRESENT,
    DEMAND_QUANTITIES_START,
    DEMAND_RELATIVE_CENTROID,
    DEMAND_RELATIVE_LOCATION,
    NEIGHBOUR_PRESENT,
    NEIGHBOUR_RELATIVE_POSITION,
    NEIGHBOUR_SUPPLIES_START,
    OBS_POSITION,
    OBS_SUPPLIES_START,
    OBS_VELOCITY,
    STEP_SIZE,
    ObservationLayout,
)

__all__ = ["SetFeaturesExtractor", "SET_EMBED_DIM", "LOG10_SCALE", "ACTIVATIONS", "set_extractor_kwargs"]

SET_EMBED_DIM = 64
"""Width of every token embedding (the features are 5 of them: own, two pools per set)."""

LOG10_SCALE = 10.0
"""Divisor of the log10 cell mass and cost: on the paper's square they span about -26 ... +24
(docs/maths.md §3.1), so this brings them to order one."""

_MEAN_VORONOI_NEIGHBOURS = 6.0  # the mean number of Voronoi neighbours of a planar point set

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
"""The extractor's hidden activations by ``TrainConfig.activation`` name."""


def set_extractor_kwargs(
    layout: ObservationLayout, activation: str, embed_dim: int = SET_EMBED_DIM, centroid_gain: float | None = None
) -> dict[str, Any]:
    """The ``features_extractor_kwargs`` of `SetFeaturesExtractor` for ``layout`` (plain data:
    they are saved in the model's metadata, `training.model_files.policy_spec`). The keys
    ``centroid_gain`` and ``step_features`` are present only when set, so models saved before
    them read as they did."""
    kwargs: dict[str, Any] = {
        "num_resources": layout.num_resources,
        "num_demand_slots": layout.num_demand_slots,
        "num_neighbours": layout.num_neighbours,
        "presence": layout.presence,
        "embed_dim": int(embed_dim),
        "activation": activation,
    }
    if centroid_gain is not None:
        kwargs["centroid_gain"] = float(centroid_gain)
    if layout.step_features:
        kwargs["step_features"] = True
    return kwargs


def _encoder(inputs: int, width: int, activation: type[nn.Module]) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, width), activation(), nn.Linear(width, width), activation())


class _AttentionPool(nn.Module):
    """Masked single-head attention read-out of a set, plus its masked mean: ``(B, 2 width)``."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.query = nn.Linear(width, width)
        self.key = nn.Linear(width, width)
        self.value = nn.Linear(width, width)
        self.scale = 1.0 / float(np.sqrt(width))

    def forward(self, own: torch.Tensor, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        scores = torch.einsum("bd,bsd->bs", self.query(own), self.key(tokens)) * self.scale
        # A finite floor rather than -inf: a set with no present token (an isolated robot) then
        # gets uniform weights that the mask zeroes, not NaN; with one present, exp(floor) is 0.
        scores = torch.where(mask, scores, torch.finfo(scores.dtype).min)
        weights = torch.where(mask, torch.softmax(scores, dim=-1), 0.0)
        attended = torch.einsum("bs,bsd->bd", weights, self.value(tokens))
        count = mask.sum(dim=-1, keepdim=True).clamp(min=1)
        mean = torch.where(mask[..., None], tokens, 0.0).sum(dim=1) / count
        return torch.cat([attended, mean], dim=-1)


class SetFeaturesExtractor(BaseFeaturesExtractor):
    """SB3 features extractor invariant to the order of the demand and neighbour tokens and to
    the contents of padding slots (module docstring).

    Args:
        observation_space: a Box of shape ``(layout.size,)``.
        num_resources, num_demand_slots, num_neighbours, presence: the `ObservationLayout`.
        embed_dim: width of every embedding; the features are ``5 * embed_dim``.
        activation: ``"tanh"``, ``"relu"`` or ``"elu"``.
        centroid_gain: if set, each demand token also gets ``tanh(centroid_gain * offset)`` of
            its centroid offset (region-normalised): near convergence the offset is ~1e-3 of the
            region while Lloyd's step, the offset over ``v_max dt``, is of order one, and a
            network fed only the raw offset must learn that gain itself.
        step_features: the layout has the step block (`supply_env.envs.layouts.STEP_LLOYD`,
            ``STEP_COUPLING``, ``STEP_ELAPSED``); the own embedding reads it as it is (two
            vectors in the unit disk and a fraction in [0, 1]).
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        num_resources: int,
        num_demand_slots: int,
        num_neighbours: int,
        presence: bool = True,
        embed_dim: int = SET_EMBED_DIM,
        activation: str = "tanh",
        centroid_gain: float | None = None,
        step_features: bool = False,
    ) -> None:
        layout = ObservationLayout(
            int(num_resources), int(num_demand_slots), int(num_neighbours), bool(presence), bool(step_features)
        )
        if observation_space.shape != (layout.size,):
            raise ValueError(
                f"observation_space must have shape ({layout.size},) for {layout}, got {observation_space.shape}"
            )
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(ACTIVATIONS)}, got {activation!r}")
        if int(embed_dim) < 1:
            raise ValueError(f"embed_dim must be >= 1, got {embed_dim!r}")
        if centroid_gain is not None and not 0.0 < float(centroid_gain) < float("inf"):
            raise ValueError(f"centroid_gain must be a positive number or None, got {centroid_gain!r}")
        self.centroid_gain = None if centroid_gain is None else float(centroid_gain)
        width = int(embed_dim)
        super().__init__(observation_space, features_dim=5 * width)
        self.layout = layout
        act = ACTIVATIONS[activation]
        k = layout.num_resources
        self.own = _encoder(OBS_SUPPLIES_START + k + STEP_SIZE * int(layout.step_features), width, act)
        extra = 0 if self.centroid_gain is None else 2
        self.demand = _encoder(layout.demand_slot_size - 1 + extra, width, act)  # every entry but the flag
        self.neighbour = _encoder(layout.neighbour_slot_size - 1, width, act)
        self.demand_pool = _AttentionPool(width)
        self.neighbour_pool = _AttentionPool(width)

    def split(self, observations: torch.Tensor) -> dict[str, torch.Tensor]:
        """The scaled own block (B, 4 + K; 9 + K with the step features), demand tokens (B, M, 8 + K; 10 + K with centroid_gain) and neighbour tokens
        (B, L, 2 + K) with their masks (B, M), (B, L); padding tokens are zeros."""
        lay = self.layout
        batch = observations.shape[0]
        dem = observations[:, lay.demands_start : lay.neighbours_start].reshape(
            batch, lay.num_demand_slots, lay.demand_slot_size
        )
        nb = observations[:, lay.neighbours_start : lay.steps_start].reshape(
            batch, lay.num_neighbours, lay.neighbour_slot_size
        )
        demand_mask = dem[..., DEMAND_PRESENT] > 0.5
        neighbour_mask = nb[..., NEIGHBOUR_PRESENT] > 0.5
        dem = torch.where(demand_mask[..., None], dem, 0.0)
        nb = torch.where(neighbour_mask[..., None], nb, 0.0)
        own = torch.cat(
            [
                observations[:, OBS_POSITION],
                observations[:, OBS_VELOCITY],
                torch.log1p(observations[:, lay.supplies].clamp(min=0.0)),
                observations[:, lay.steps_start : lay.features_size],  # empty without the step block
            ],
            dim=-1,
        )
        demand = torch.cat(
            [
                dem[..., DEMAND_MEMBER : DEMAND_MEMBER + 1],
                dem[..., DEMAND_RELATIVE_LOCATION],
                dem[..., DEMAND_RELATIVE_CENTROID],
                dem[..., DEMAND_LOG_MASS : DEMAND_LOG_MASS + 1] / LOG10_SCALE,
                dem[..., DEMAND_LOG_COST : DEMAND_LOG_COST + 1] / LOG10_SCALE,
                dem[..., DEMAND_NEIGHBOUR_COUNT : DEMAND_NEIGHBOUR_COUNT + 1] / _MEAN_VORONOI_NEIGHBOURS,
                torch.log1p(dem[..., DEMAND_QUANTITIES_START:].clamp(min=0.0)),
            ],
            dim=-1,
        )
        if self.centroid_gain is not None:  # padding stays 0: tanh(0) = 0
            demand = torch.cat([demand, torch.tanh(self.centroid_gain * dem[..., DEMAND_RELATIVE_CENTROID])], dim=-1)
        neighbour = torch.cat(
            [
                nb[..., NEIGHBOUR_RELATIVE_POSITION],
                torch.log1p(nb[..., NEIGHBOUR_SUPPLIES_START:].clamp(min=0.0)),
            ],
            dim=-1,
        )
        return {
            "own": own,
            "demand": demand,
            "demand_mask": demand_mask,
            "neighbour": neighbour,
            "neighbour_mask": neighbour_mask,
        }

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        parts = self.split(observations)
        own = self.own(parts["own"])
        demand = self.demand_pool(own, self.demand(parts["demand"]), parts["demand_mask"])
        neighbour = self.neighbour_pool(own, self.neighbour(parts["neighbour"]), parts["neighbour_mask"])
        return torch.cat([own, demand, neighbour], dim=-1)
