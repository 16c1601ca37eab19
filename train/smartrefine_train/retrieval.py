"""Batched lane retrieval around anchors and the per-destination softmax, in plain PyTorch.

Retrieval builds the candidate pairs (lane point j, mode k of j's scene) for every scene at once,
keeps those strictly inside the mode's radius, and returns them lane-major (for each lane point,
its scene's modes in order): the order the official edge list has, so that sums over a
destination's edges run in the same order.

Most of a scene's lane points lie far from every anchor. With `LaneBlocks` (runs of consecutive
lane points of one scene and their bounding boxes, made once per batch) retrieval first drops
the blocks whose box misses the scene's anchors by more than the largest radius (with a margin),
then runs the exact test on the points left: the same edges, in the same order, with the same
offsets, at a fraction of the cost."""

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


BLOCK = 16
"""Lane points per block of the pre-filter."""

PREFILTER_MARGIN = 0.5
"""Metres added to the pre-filter's boxes, far more than any f32 rounding of the exact test."""


@dataclass
class LaneBlocks:
    """A batch's lane points cut into blocks of at most `BLOCK` consecutive points of one scene:
    block b holds points `start[b] .. start[b] + size[b]`, belongs to scene `scene[b]` and has
    the bounding box `low[b]` .. `high[b]` [2]."""

    start: torch.Tensor
    size: torch.Tensor
    scene: torch.Tensor
    low: torch.Tensor
    high: torch.Tensor

    @staticmethod
    def of(lane_positions: torch.Tensor, lane_offsets: torch.Tensor) -> "LaneBlocks":
        sizes = lane_offsets[1:] - lane_offsets[:-1]
        per_scene = (sizes + BLOCK - 1) // BLOCK
        scene = torch.repeat_interleave(torch.arange(sizes.shape[0]), per_scene)
        first = torch.cumsum(per_scene, 0) - per_scene  # first block of each scene
        within = torch.arange(scene.shape[0]) - first[scene]
        start = lane_offsets[:-1][scene] + within * BLOCK
        size = torch.minimum(lane_offsets[1:][scene] - start, torch.full_like(start, BLOCK))
        block_of_lane = torch.repeat_interleave(torch.arange(scene.shape[0]), size)
        index = block_of_lane.unsqueeze(-1).expand(-1, 2)
        shape = (scene.shape[0], 2)
        positions = lane_positions.detach()
        low = positions.new_zeros(shape).scatter_reduce_(0, index, positions, "amin", include_self=False)
        high = positions.new_zeros(shape).scatter_reduce_(0, index, positions, "amax", include_self=False)
        return LaneBlocks(start=start, size=size, scene=scene, low=low, high=high)

    def candidates(self, anchors: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
        """Ascending indices of the lane points in blocks that may hold a point within `radius`
        [S, K] of an anchor [S, K, 2] of their scene (a superset of the points that do)."""
        reach = radius.detach().max(-1).values.unsqueeze(-1) + PREFILTER_MARGIN  # [S, 1]
        anchors = anchors.detach()
        low = (anchors.min(1).values - reach)[self.scene]
        high = (anchors.max(1).values + reach)[self.scene]
        near = ((self.low <= high) & (self.high >= low)).all(-1)
        keep = near.nonzero(as_tuple=True)[0]
        start, size = self.start[keep], self.size[keep]
        total = int(size.sum())
        first = torch.cumsum(size, 0) - size
        owner = torch.repeat_interleave(torch.arange(keep.shape[0]), size)
        return start[owner] + torch.arange(total) - first[owner]


def radius_edges(
    lane_positions: torch.Tensor,
    lane_scene: torch.Tensor,
    anchors: torch.Tensor,
    radius: torch.Tensor,
    blocks: LaneBlocks | None = None,
) -> Edges:
    """Lane points strictly closer than `radius` [S, K] to `anchors` [S, K, 2].

    `lane_scene` [L] names each lane point's scene; a point is only paired with its own scene's
    anchors. With `blocks` (of these lane points), only the points of blocks near the anchors
    are tested; the result is the same."""
    scenes = anchors.shape[0]
    if blocks is not None:
        points = blocks.candidates(anchors, radius)
        lane_positions, lane_scene = lane_positions[points], lane_scene[points]
    offset = lane_positions.unsqueeze(1) - anchors[lane_scene]  # [L, K, 2]
    distance = torch.norm(offset, p=2, dim=-1)  # [L, K]
    inside = distance < radius[lane_scene]
    lane, mode = inside.nonzero(as_tuple=True)  # lane-major, modes ascending
    dst = mode * scenes + lane_scene[lane]
    offset = offset[lane, mode]
    if blocks is not None:
        lane = points[lane]
    return Edges(src=lane, dst=dst, offset=offset)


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
