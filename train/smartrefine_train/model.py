"""The SmartRefine refinement model (docs/model.md) in PyTorch, batched over scenes without a graph
library. Parameter names equal the official `TargetRegion` names, so official checkpoints load
into it and its state_dict loads into the engine.

Inside the model, per-mode rows are mode-major (row = mode * S + scene), the official layout:
element-wise kernels take a scalar path for a tensor's tail elements, which can differ from the
vectorised path in the last bit (atan2, sigmoid, elu), so matching the official results bit for
bit needs every element at the official position. Inputs and outputs are [S, K, ...]."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import HIDDEN, RefineConfig
from .data import SceneBatch
from .retrieval import Edges, LaneBlocks, radius_edges, scatter_sum, segment_softmax


def _mlp(inputs: int, outputs: int, hidden: int = HIDDEN) -> nn.Sequential:
    """Linear -> LayerNorm -> ReLU -> Linear (parameters at indices 0, 1, 3)."""
    return nn.Sequential(nn.Linear(inputs, hidden), nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, outputs))


def _to_rows(t: torch.Tensor) -> torch.Tensor:
    """[S, K, ...] -> mode-major rows [K * S, ...]."""
    return t.transpose(0, 1).reshape((-1,) + tuple(t.shape[2:]))


def _to_scenes(t: torch.Tensor, scenes: int) -> torch.Tensor:
    """Mode-major rows [K * S, ...] -> [S, K, ...]."""
    return t.reshape((-1, scenes) + tuple(t.shape[1:])).transpose(0, 1)


def _rotation(angle: torch.Tensor) -> torch.Tensor:
    """[[cos, -sin], [sin, cos]] of `angle` [...], shape [..., 2, 2]; a row vector times it is
    rotated by -angle."""
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack((torch.stack((c, -s), -1), torch.stack((s, c), -1)), -2)


def _rotate_rows(v: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """Row vectors `v` [E, 2] times their matrices `rotation` [E, 2, 2]."""
    return torch.bmm(v.unsqueeze(-2), rotation).squeeze(-2)


class EdgeEmbedding(nn.Module):
    """Edge features -> one 64-vector per edge (official `MultipleInputEmbedding`, 3 inputs)."""

    def __init__(self, hidden: int = HIDDEN):
        super().__init__()
        self.module_list = nn.ModuleList([_mlp(2, hidden) for _ in range(3)])
        self.aggr_embed = nn.Sequential(nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.LayerNorm(hidden))

    def forward(self, continuous: list, categorical: torch.Tensor) -> torch.Tensor:
        """`continuous`: per input either [E, 2] features, or a pair ([R, 2] features, [E] row
        index) for an input shared by many edges, embedded once per row and then gathered.
        `categorical` [E, 64]: the sum of the lane-flag embeddings."""
        parts = []
        for module, c in zip(self.module_list, continuous):
            if isinstance(c, tuple):
                features, index = c
                parts.append(module(features).index_select(0, index))
            else:
                parts.append(module(c))
        # Sequential adds: bit-identical to the official stack-and-sum, without the copies.
        z = parts[0] + parts[1] + parts[2]
        return self.aggr_embed(z + categorical)


def lane_kinds(scenes: SceneBatch) -> torch.Tensor:
    """Each lane point's flag combination as one index in 0..11: (intersection * 3 + turn) * 2 +
    traffic control."""
    return (scenes.lane_is_intersection * 3 + scenes.lane_turn_direction) * 2 + scenes.lane_traffic_control


_KIND_FLAGS = torch.tensor([[i, t, c] for i in range(2) for t in range(3) for c in range(2)])


class AnchorLaneEncoder(nn.Module):
    """One segment's block: attention from each anchor's query state to the lane points in its
    radius, gated update, residual MLP (official `ALEncoderWithAo`)."""

    def __init__(self, hidden: int = HIDDEN, heads: int = 8, dropout: float = 0.1):
        super().__init__()
        self.heads = heads
        self.lane_embed = EdgeEmbedding(hidden)
        self.lin_q = nn.Linear(hidden, hidden)
        self.lin_k = nn.Linear(hidden, hidden)
        self.lin_v = nn.Linear(hidden, hidden)
        self.lin_self = nn.Linear(hidden, hidden)
        self.attn_drop = nn.Dropout(dropout)
        self.lin_ih = nn.Linear(hidden, hidden)
        self.lin_hh = nn.Linear(hidden, hidden)
        self.out_proj = nn.Linear(hidden, hidden)
        self.proj_drop = nn.Dropout(dropout)
        self.norm1 = nn.LayerNorm(hidden)
        self.norm2 = nn.LayerNorm(hidden)
        self.mlp = nn.Sequential(
            nn.Linear(hidden, hidden * 4), nn.ReLU(), nn.Dropout(dropout), nn.Linear(hidden * 4, hidden), nn.Dropout(dropout)
        )
        self.is_intersection_embed = nn.Parameter(torch.zeros(2, hidden))
        self.turn_direction_embed = nn.Parameter(torch.zeros(3, hidden))
        self.traffic_control_embed = nn.Parameter(torch.zeros(2, hidden))

    def flag_table(self) -> torch.Tensor:
        """The summed flag embedding of each of the 12 flag combinations (see `lane_kinds`),
        added in the official order (intersection + turn) + traffic control."""
        i, t, c = _KIND_FLAGS.unbind(-1)
        return self.is_intersection_embed[i] + self.turn_direction_embed[t] + self.traffic_control_embed[c]

    def forward(self, x, lane_vectors, lane_kind, edges: Edges, to_origin, rotation) -> torch.Tensor:
        """`x` [A, 64] query states; `lane_vectors` [L, 2] and `lane_kind` [L] (`lane_kinds`) of
        the batch's lane points; `to_origin` [A, 2] = agent origin - anchor; `rotation`
        [A, 2, 2] into each anchor's frame."""
        rows, hidden = x.shape
        xn = self.norm1(x)
        src, dst = edges.src, edges.dst
        rot = rotation.index_select(0, dst)
        # Inputs that depend only on the anchor are computed per anchor and gathered. A GEMM of 1
        # or 2 rows rounds differently from a larger one, so with fewer than 3 edges or anchors
        # the official per-edge products are kept.
        per_anchor = len(edges) >= 3 and rows >= 3
        to_origin = _rotate_rows(to_origin, rotation)
        lane = self.lane_embed(
            [
                _rotate_rows(lane_vectors.index_select(0, src), rot),
                _rotate_rows(edges.offset, rot),
                (to_origin, dst) if per_anchor else to_origin.index_select(0, dst),
            ],
            F.embedding(lane_kind.index_select(0, src), self.flag_table()),
        )
        head = hidden // self.heads
        if per_anchor:
            query = self.lin_q(xn).index_select(0, dst)
        else:
            query = self.lin_q(xn.index_select(0, dst))
        query = query.view(-1, self.heads, head)
        key = self.lin_k(lane).view(-1, self.heads, head)
        value = self.lin_v(lane).view(-1, self.heads, head)
        alpha = (query * key).sum(dim=-1) / head**0.5
        alpha = self.attn_drop(segment_softmax(alpha, dst, rows))
        message = scatter_sum(value * alpha.unsqueeze(-1), dst, rows).view(rows, hidden)
        gate = torch.sigmoid(self.lin_ih(message) + self.lin_hh(xn))
        update = message + gate * (self.lin_self(xn) - message)
        x = x + self.proj_drop(self.out_proj(update))
        return x + self.mlp(self.norm2(x))


class OffsetDecoder(nn.Module):
    """Query state -> offsets and Laplace scales of one segment's steps (official `MLPDeltaDecoder`)."""

    def __init__(self, steps: int, hidden: int = HIDDEN, min_scale: float = 1e-3):
        super().__init__()
        self.steps, self.min_scale = steps, min_scale
        self.loc = _mlp(hidden, steps * 2, hidden)
        self.scale = _mlp(hidden, steps * 2, hidden)

    def forward(self, h):
        loc = self.loc(h).view(-1, self.steps, 2)
        scale = F.elu(self.scale(h)).view(-1, self.steps, 2) + 1.0
        return loc, scale + self.min_scale


class LogitDecoder(nn.Module):
    """Query state -> mode logit (official `MLPDeltaDecoderPi`)."""

    def __init__(self, hidden: int = HIDDEN):
        super().__init__()
        self.pi = _mlp(hidden, 1, hidden)

    def forward(self, h):
        return self.pi(h).squeeze(-1)


class ScoreDecoder(nn.Module):
    """GRU state -> quality score in [0, 1] (official `MLPDeltaDecoderScore`, with_last=False)."""

    def __init__(self, hidden: int = HIDDEN):
        super().__init__()
        self.pi = nn.Sequential(*_mlp(hidden, 1, hidden), nn.Tanh())

    def forward(self, h):
        return (self.pi(h).squeeze(-1) + 1) / 2


@dataclass
class RefineOutput:
    """Per-iteration results, each [S, K, ...]. `offsets[i]`, `scales[i]`, `logits[i]` come from
    iteration i; `trajs[i]` is the trajectory before iteration i (index 0: the proposals; the
    last: the final output); `scores[i]` is the quality score after i iterations; `edges`
    [S, I, N, K] counts the lane points retrieved per anchor. Offsets, scales, logits and scores
    carry gradients; trajs do not."""

    offsets: list = field(default_factory=list)
    scales: list = field(default_factory=list)
    logits: list = field(default_factory=list)
    scores: list = field(default_factory=list)
    trajs: list = field(default_factory=list)
    edges: torch.Tensor | None = None
    # The query state of every mode after 0..I iterations (mode-major rows [K * S, 64],
    # detached): what the score GRU reads.
    states: list = field(default_factory=list)
    # The joint model only (docs/joint.md): t* of every ordered pair, [I, N, K, P] (see
    # `joint.pair_list` for the pair order); None for the per-agent model.
    closest: torch.Tensor | None = None


class RefinementModel(nn.Module):
    def __init__(self, config: RefineConfig, prefilter: bool = True):
        super().__init__()
        self.config = config
        # Retrieval skips lane blocks far from every anchor (same edges; see `retrieval`).
        self.prefilter = prefilter
        c = config
        self.fc_encoder = nn.Sequential(nn.Linear(c.embed_dim, HIDDEN))
        self.target_al_encoder = nn.Sequential(
            *[AnchorLaneEncoder(HIDDEN, c.num_heads, c.dropout) for _ in range(c.segments)]
        )
        self.refine_decoder = nn.Sequential(OffsetDecoder(c.steps_per_segment))
        self.refine_pi_decoder = nn.Sequential(LogitDecoder())
        self.pos_embed = nn.Parameter(torch.zeros(c.iterations + 1, 1, HIDDEN))
        self.refine_score_decoder = nn.Sequential(nn.GRU(HIDDEN, HIDDEN), ScoreDecoder())
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """The official initialisation: Xavier-uniform linear weights, zero biases, unit layer
        norms, GRU input weights Xavier and recurrent weights orthogonal per gate, lane-flag
        embeddings N(0, 0.02), position embedding zero."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.GRU):
                for name, p in m.named_parameters():
                    for gate in p.chunk(3, 0):
                        if name.startswith("weight_ih"):
                            nn.init.xavier_uniform_(gate)
                        elif name.startswith("weight_hh"):
                            nn.init.orthogonal_(gate)
                        else:
                            nn.init.zeros_(gate)
            elif isinstance(m, AnchorLaneEncoder):
                for p in (m.is_intersection_embed, m.turn_direction_embed, m.traffic_control_embed):
                    nn.init.normal_(p, mean=0.0, std=0.02)
        nn.init.zeros_(self.pos_embed)

    def check_batch(self, scenes: SceneBatch) -> None:
        c = self.config
        s, k, t = scenes.scenes, scenes.modes, scenes.steps
        if t != c.future_steps or scenes.embed.shape[-1] != c.embed_dim:
            raise ValueError(
                f"scene batch has T = {t}, D = {scenes.embed.shape[-1]}; "
                f"the model needs T = {c.future_steps}, D = {c.embed_dim}"
            )
        if k < 1 or s < 1:
            raise ValueError("scene batch has no scenes or no modes")

    def interaction(self, scenes: SceneBatch):
        """What the segment blocks' interaction step needs of a batch (the joint model's pairs);
        None: the per-agent model has no interaction step."""
        return None

    def interact(self, segment: int, x, scene_traj, origin, rotation, context, closest: list):
        """The interaction step before segment block `segment` (docs/joint.md); the per-agent
        model has none."""
        return x

    def forward(self, scenes: SceneBatch, iterations: int | None = None) -> RefineOutput:
        c = self.config
        iterations = c.iterations if iterations is None else iterations
        if not 0 <= iterations <= c.iterations:
            raise ValueError(f"iterations = {iterations}; the model has position embeddings for 0..{c.iterations}")
        self.check_batch(scenes)
        context = self.interaction(scenes)
        # Each agent retrieves from its own scene's lane points: a multi-agent batch becomes one
        # agent per row, each with a copy of its scene's lanes (rows and outputs stay per agent).
        scenes = scenes.per_agent()
        s, k, t = scenes.scenes, scenes.modes, scenes.steps
        rows = s * k
        out = RefineOutput()

        scene_of_row = torch.arange(s).repeat(k)
        heading = -scenes.agent_heading
        sin, cos = torch.sin(heading), torch.cos(heading)
        to_scene = torch.stack((torch.stack((cos, -sin), -1), torch.stack((sin, cos), -1)), -2)[scene_of_row]
        origin = scenes.agent_origin[scene_of_row]
        lane_scene = scenes.lane_scene
        lane_kind = lane_kinds(scenes)
        blocks = LaneBlocks.of(scenes.lane_positions, scenes.lane_offsets) if self.prefilter else None

        x = self.fc_encoder[0](_to_rows(scenes.embed))
        gru, score_head = self.refine_score_decoder
        out.scores.append(_to_scenes(score_head(gru(x.unsqueeze(0))[0][-1] + self.pos_embed[0]), s))
        history = [x.detach()]

        traj = _to_rows(scenes.traj).detach()
        out.trajs.append(scenes.traj.detach())
        edge_counts, closest_all = [], []
        for it in range(iterations):
            scene_traj = torch.bmm(traj, to_scene) + origin.unsqueeze(1)
            prefix = torch.cat((traj.new_zeros(rows, 1, 2), traj[:, :-1]), dim=1)
            length = torch.norm(traj - prefix, dim=-1).sum(-1)
            radius = (length * c.radius_factor(it)).clamp(min=c.r_lo, max=c.r_hi)
            pos = self.pos_embed[it + 1]
            locs, scales, counts, closest = [], [], [], []
            for seg, block in enumerate(self.target_al_encoder):
                end = c.segment_end(seg)
                anchor, before = scene_traj[:, end], scene_traj[:, end - 1]
                edges = radius_edges(
                    scenes.lane_positions, lane_scene, _to_scenes(anchor, s), _to_scenes(radius, s), blocks
                )
                counts.append(_to_scenes(edges.counts(rows), s))
                theta = torch.atan2(anchor[:, 1:2] - before[:, 1:2], anchor[:, 0:1] - before[:, 0:1])
                rotation = _rotation(theta.squeeze(-1))
                if context is not None:
                    x = self.interact(seg, x, scene_traj, origin, rotation, context, closest)
                x = block(x, scenes.lane_vectors, lane_kind, edges, origin - anchor, rotation)
                loc, scale = self.refine_decoder[0](x + pos)
                locs.append(loc)
                scales.append(scale)
            loc, scale = torch.cat(locs, dim=-2), torch.cat(scales, dim=-2)
            out.offsets.append(_to_scenes(loc, s))
            out.scales.append(_to_scenes(scale, s))
            out.logits.append(_to_scenes(self.refine_pi_decoder[0](x + pos), s))
            sequence = torch.stack(history + [x])
            out.scores.append(_to_scenes(score_head(gru(sequence)[0][-1] + pos), s))
            history.append(x.detach())
            edge_counts.append(torch.stack(counts, dim=1))
            if closest:
                closest_all.append(torch.stack(closest))
            x = x.detach()
            traj = traj + loc.detach()
            out.trajs.append(_to_scenes(traj, s))
        out.states = history
        if edge_counts:
            out.edges = torch.stack(edge_counts, dim=1)
        else:
            out.edges = torch.zeros(s, 0, c.segments, k, dtype=torch.long)
        if context is not None:
            out.closest = torch.stack(closest_all) if closest_all else None
        return out
