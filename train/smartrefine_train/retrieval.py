"""Batched lane retrieval around anchors and the per-destination softmax, in plain PyTorch.

Retrieval builds the candidate pairs (lane point j, mode k of j's scene) for every scene at once,
keeps those strictly inside the mode's radius, and returns them lane-major (for each lane point,
its scene's modes in order): the order the official edge list has, so that sums over a
destination's edges run in the same order."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Edges:
    """Lane point -> anchor edges of one segment: `src` lane point index, `dst` anchor row
    (mode * S + scene), `offset` = lane position - anchor (scene frame)."""

    src: torch.Tensor
    dst: torch.Tensor
    offset: torch.Tensor

    def __len__(self) -> int:
        return int(self.src.shape[0])

    def counts(self, rows: int) -> torch.Tensor:
        """Edges per destination row."""
        return torch.bincount(self.dst, minlength=rows)


def radius_edges(
    lane_positions: torch.Tensor,
    lane_scene: torch.Tensor,
    anchors: torch.Tensor,
    radius: torch.Tensor,
) -> Edges:
    """Lane points strictly closer than `radius` [S, K] to `anchors` [S, K, 2].

    `lane_scene` [L] names each lane point's scene; a point is only paired with its own scene's
    anchors."""
    scenes = anchors.shape[0]
    offset = lane_positions.unsqueeze(1) - anchors[lane_scene]  # [L, K, 2]
    distance = torch.norm(offset, p=2, dim=-1)  # [L, K]
    inside = distance < radius[lane_scene]
    lane, mode = inside.nonzero(as_tuple=True)  # lane-major, modes ascending
    return Edges(src=lane, dst=mode * scenes + lane_scene[lane], offset=offset[lane, mode])


def segment_softmax(logits: torch.Tensor, index: torch.Tensor, groups: int) -> torch.Tensor:
    """Softmax of `logits` [E, H] over the edges that share a destination `index` [E].

    Shifted by the (detached) group maximum; the sum carries a 1e-16 guard, as the official
    graph library does."""
    expanded = index.unsqueeze(-1).expand_as(logits)
    shape = (groups,) + tuple(logits.shape[1:])
    peak = logits.new_zeros(shape).scatter_reduce_(
        0, expanded, logits.detach(), reduce="amax", include_self=False
    )
    weights = (logits - peak.index_select(0, index)).exp()
    total = logits.new_zeros(shape).scatter_add_(0, expanded, weights) + 1e-16
    return weights / total.index_select(0, index)


def scatter_sum(values: torch.Tensor, index: torch.Tensor, groups: int) -> torch.Tensor:
    """Sum of `values` [E, ...] per destination `index` [E], in edge order; zero for none."""
    expanded = index.view((-1,) + (1,) * (values.dim() - 1)).expand_as(values)
    shape = (groups,) + tuple(values.shape[1:])
    return values.new_zeros(shape).scatter_add_(0, expanded, values)
