"""The joint model (docs/joint.md) in PyTorch: the official refinement model of `model.py`, weight
for weight, plus one interaction block per segment (`interact_encoder.<s>`) that lets each agent's
trajectory attend to the other agents of its world (mode k of every agent of a scene) at their
points of closest approach, before the segment's lane attention. Also the joint training loss (the
best world beside the official per-agent terms), the joint metrics (avgMinFDE, actor collision
rate) and reading / writing joint weight files (metadata `model = joint`).

Rows stay mode-major as in `model.py` (row = mode * A + agent). The pairs of a batch, P in all, are
ordered by scene, then query agent a, then source agent b != a ascending (`pair_list`); the edges
of the interaction are those pairs repeated per mode, mode-major, so that the softmax and the sum
over a query's sources run over b in ascending order."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from .config import HIDDEN, RefineConfig
from .data import SceneBatch
from .losses import LossParts, SCORE_WEIGHT, laplace_nll, refinement_loss, summed_l2
from .model import RefineOutput, RefinementModel, _mlp, _rotate_rows
from .retrieval import scatter_sum, segment_softmax
from .weights import read_safetensors, save_model, strip_prefix

MAX_JOINT_AGENTS = 64
"""The most agents of one scene the joint model refines (docs/joint.md, "Sizes, names, limits")."""

PAIR_FEATURES = 8
MODEL_KEY, JOINT = "model", "joint"


class InteractionEncoder(nn.Module):
    """One segment's interaction block (docs/joint.md, "The interaction step")."""

    def __init__(self, hidden: int = HIDDEN, heads: int = 8):
        super().__init__()
        self.heads = heads
        self.edge_embed = _mlp(PAIR_FEATURES, hidden, hidden)
        self.norm = nn.LayerNorm(hidden)
        self.lin_src = nn.Linear(hidden, hidden)
        self.edge_norm = nn.LayerNorm(hidden)
        self.lin_q = nn.Linear(hidden, hidden)
        self.lin_k = nn.Linear(hidden, hidden)
        self.lin_v = nn.Linear(hidden, hidden)
        self.lin_ih = nn.Linear(hidden, hidden)
        self.lin_hh = nn.Linear(hidden, hidden)
        self.out_proj = nn.Linear(hidden, hidden, bias=False)

    def reset_parameters(self, zero_out: bool = False) -> None:
        """Xavier-uniform weights and zero biases (as the official blocks), unit layer norms;
        `zero_out`: the update projection at zero, so that the block starts as the identity."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        if zero_out:
            nn.init.zeros_(self.out_proj.weight)

    def forward(self, x: torch.Tensor, features: torch.Tensor, src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
        """`x` [R, 64] query states (all rows from one snapshot); `features` [E, 8] of the edges
        source row `src` -> query row `dst` [E]."""
        rows, hidden = x.shape
        xn = self.norm(x)
        pair = self.edge_norm(self.edge_embed(features) + self.lin_src(xn).index_select(0, src))
        head = hidden // self.heads
        query = self.lin_q(xn).index_select(0, dst).view(-1, self.heads, head)
        key = self.lin_k(pair).view(-1, self.heads, head)
        value = self.lin_v(pair).view(-1, self.heads, head)
        alpha = segment_softmax((query * key).sum(dim=-1) / head**0.5, dst, rows)
        message = scatter_sum(value * alpha.unsqueeze(-1), dst, rows).view(rows, hidden)
        gate = torch.sigmoid(self.lin_ih(message) + self.lin_hh(xn))
        # No pair: message 0, so the update is exactly 0 (out_proj has no bias).
        return x + self.out_proj(gate * message)


def pair_list(agent_offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Every ordered pair (a, b), a != b, of agents of one scene: query `a` [P] and source `b`
    [P], ordered by scene, then a, then b ascending."""
    queries, sources = [], []
    for s in range(int(agent_offsets.shape[0]) - 1):
        first, last = int(agent_offsets[s]), int(agent_offsets[s + 1])
        n = last - first
        if n < 2:
            continue
        a = torch.arange(first, last).repeat_interleave(n - 1)
        b = torch.arange(first, last).repeat(n, 1)
        b = b[~torch.eye(n, dtype=torch.bool)]
        queries.append(a)
        sources.append(b)
    if not queries:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    return torch.cat(queries), torch.cat(sources)


@dataclass
class JointContext:
    """A batch's pairs: `query`, `source` [P] agent indices; edges [K * P] as rows."""

    query: torch.Tensor
    source: torch.Tensor
    agents: int
    modes: int

    @property
    def pairs(self) -> int:
        return int(self.query.shape[0])

    def edge_rows(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(source rows, query rows) of the K * P edges, mode-major."""
        shift = (torch.arange(self.modes) * self.agents).unsqueeze(-1)
        return (shift + self.source).reshape(-1), (shift + self.query).reshape(-1)


def pair_features(scene_traj, origin, rotation, src, dst, start: int, length: int):
    """docs/joint.md "Geometry of a pair" for edges src -> dst (rows) in segment steps
    [start, start + length): the features [E, 8] and t* - start [E]. `scene_traj` [R, T, 2] (the
    iteration's start, scene frame), `origin` [R, 2], `rotation` [R, 2, 2] (into each row's
    anchor frame)."""
    window = scene_traj[:, start:start + length]
    rel = window.index_select(0, src) - window.index_select(0, dst)  # [E, L, 2]: Ys[b] - Ys[a]
    dx, dy = rel[..., 0], rel[..., 1]
    d2 = dx * dx + dy * dy  # each square rounded on its own, then the sum
    closest = torch.argmin(d2, dim=1)  # the first of equal minima
    e = torch.arange(src.shape[0])
    previous = torch.cat((origin.unsqueeze(1), scene_traj[:, :-1]), dim=1)
    step = scene_traj - previous  # v[t] = Ys[t] - Ys[t-1], Ys[-1] = origin
    at = start + closest
    rot = rotation.index_select(0, dst)
    features = torch.cat(
        (
            _rotate_rows(rel[e, closest], rot),
            _rotate_rows(step[dst, at], rot),
            _rotate_rows(step[src, at], rot),
            torch.sqrt(d2[e, closest]).unsqueeze(-1),
            (closest.to(scene_traj.dtype) / length).unsqueeze(-1),
        ),
        dim=-1,
    )
    return features, closest


class JointModel(RefinementModel):
    """The joint model: `RefinementModel` plus `interact_encoder.<s>` for every segment."""

    def __init__(self, config: RefineConfig, prefilter: bool = True, zero_interaction: bool = False):
        super().__init__(config, prefilter)
        self.interact_encoder = nn.Sequential(*[InteractionEncoder(HIDDEN, config.num_heads) for _ in range(config.segments)])
        for block in self.interact_encoder:
            block.reset_parameters(zero_out=zero_interaction)

    def interaction(self, scenes: SceneBatch) -> JointContext:
        offsets = scenes.offsets_of_agents()
        counts = offsets[1:] - offsets[:-1]
        if counts.numel() and int(counts.max()) > MAX_JOINT_AGENTS:
            s = int(torch.argmax(counts))
            raise ValueError(f"scene {s} has {int(counts[s])} agents; the joint model refines at most "
                             f"{MAX_JOINT_AGENTS} per scene")
        query, source = pair_list(offsets)
        return JointContext(query=query, source=source, agents=scenes.agents, modes=scenes.modes)

    def interact(self, segment, x, scene_traj, origin, rotation, context: JointContext, closest: list):
        c = self.config
        length = c.steps_per_segment
        if context.pairs == 0:
            closest.append(torch.zeros(context.modes, 0, dtype=torch.long))
            return x
        src, dst = context.edge_rows()
        features, t = pair_features(scene_traj, origin, rotation, src, dst, segment * length, length)
        closest.append(t.view(context.modes, context.pairs))
        return self.interact_encoder[segment](x, features, src, dst)

    def official_state(self) -> dict:
        return {n: v for n, v in self.state_dict().items() if not n.startswith("interact_encoder.")}


def joint_from_official(official: RefinementModel, zero_interaction: bool = True) -> JointModel:
    """A joint model holding `official`'s parameters, its interaction blocks fresh (by default
    with out_proj = 0: it computes exactly the per-agent model until trained)."""
    model = JointModel(official.config, official.prefilter, zero_interaction=zero_interaction)
    missing, unexpected = model.load_state_dict(official.state_dict(), strict=False)
    assert not unexpected and all(n.startswith("interact_encoder.") for n in missing)
    return model


def joint_from_state(state: dict, metadata: dict | None = None) -> JointModel:
    state = strip_prefix(state)
    config = RefineConfig.from_state_dict(state, metadata)
    model = JointModel(config)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ValueError(f"weights do not fit the joint model: missing {missing[:5]}, unexpected {unexpected[:5]}")
    for name, value in state.items():
        if tuple(value.shape) != tuple(expected[name].shape):
            raise ValueError(f"{name}: shape {list(value.shape)}, the model needs {list(expected[name].shape)}")
    model.load_state_dict({n: v.to(torch.float32) for n, v in state.items()})
    return model


def load_joint(path: str | Path) -> JointModel:
    state, metadata = read_safetensors(path)
    if metadata.get(MODEL_KEY) != JOINT:
        raise ValueError(f"{path}: metadata model = {metadata.get(MODEL_KEY)!r}, a joint file has model = joint")
    return joint_from_state(state, metadata)


def save_joint(model: JointModel, path: str | Path, metadata: dict | None = None) -> None:
    """The official names, `interact_encoder.<s>.*` and the metadata `model = joint`."""
    save_model(model, path, {**(metadata or {}), MODEL_KEY: JOINT})


# ---------------------------------------------------------------------------------------------
# Training loss


def best_worlds(error: torch.Tensor, agent_scene: torch.Tensor, scenes: int) -> torch.Tensor:
    """The world (mode) of each scene with the lowest summed error over its agents, [S], from
    per-agent errors `error` [A, K]."""
    world = error.new_zeros(scenes, error.shape[1]).index_add_(0, agent_scene, error)
    return world.argmin(dim=-1)


@dataclass
class JointLossParts:
    total: torch.Tensor
    per_agent: LossParts  # the official terms (and the smoothness term) of losses.py
    world_regression: torch.Tensor  # mean over iterations of the best world's Laplace NLL
    world_score: torch.Tensor  # mean over I + 1 of the best world's score L1 (before 0.01)

    def items(self) -> dict[str, float]:
        out = {f"agent_{k}": v for k, v in self.per_agent.items().items()}
        out.update(total=float(self.total.detach()), world_regression=float(self.world_regression.detach()),
                   world_score=float(self.world_score.detach()))
        return out


def joint_loss(out: RefineOutput, batch: SceneBatch, world_weight: float = 1.0, **official) -> JointLossParts:
    """The per-agent official loss (`refinement_loss`, with `official` options such as the
    smoothness term) plus `world_weight` x (the best world's Laplace NLL + 0.01 x its score L1).

    For the state after iteration i (i = 0: the proposals), the best world w_i of a scene has the
    lowest summed L2 (over valid steps) over the scene's agents; NLL_i (i >= 1) is the Laplace NLL
    of every agent's mode w_i with iteration i's scale, mean over the valid step coordinates; the
    score term is |score_i[a, w_i] - target_i[a]| averaged over agents, with the official target
    formed from each agent's error in its scene's best world, e_i[a] = d_i[a, w_i]:
    clamp((max_i e - e_i) / (max_i e - min_i e + 1e-6), 0, 1)."""
    valid = batch.valid_mask().bool()
    per_agent = refinement_loss(out, batch.gt, valid, **official)
    scene, scenes = batch.agent_scene, batch.scene_count
    rows = torch.arange(batch.agents)
    trajs = [out.trajs[0]]
    for offset in out.offsets:
        trajs.append(trajs[-1] + offset)
    chosen, errors = [], []
    for y in trajs:
        error = summed_l2(y, batch.gt, valid)
        world = best_worlds(error.detach(), scene, scenes)[scene]
        chosen.append(world)
        errors.append(error[rows, world])
    e = torch.stack(errors)  # [I + 1, A]
    low, high = e.min(0).values, e.max(0).values
    target = ((high - e) / ((high - low) + 1e-6)).clamp(0, 1)
    score = sum(F.l1_loss(out.scores[i][rows, w], target[i]) for i, w in enumerate(chosen)) / len(chosen)
    regression = 0.0
    for i in range(1, len(trajs)):
        w = chosen[i]
        if not bool(valid.any()):
            regression = regression + 0.0 * out.scales[i - 1].sum()
            continue
        regression = regression + laplace_nll(trajs[i][rows, w][valid], out.scales[i - 1][rows, w][valid], batch.gt[valid])
    regression = regression / (len(trajs) - 1)
    total = per_agent.total + world_weight * (regression + SCORE_WEIGHT * score)
    return JointLossParts(total=total, per_agent=per_agent, world_regression=regression, world_score=score)


# ---------------------------------------------------------------------------------------------
# Joint metrics (as src/metrics/joint.rs defines them)

COLLISION_THRESHOLD = 1.0


def to_scene_frame(traj: torch.Tensor, origin: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """Agent-frame points [A, ..., 2] into the scene frame (f64)."""
    c, s = torch.cos(heading.double()), torch.sin(heading.double())
    shape = (-1,) + (1,) * (traj.dim() - 2)
    c, s = c.view(shape), s.view(shape)
    x, y = traj[..., 0].double(), traj[..., 1].double()
    o = origin.double()
    return torch.stack((o[:, 0].view(shape) + c * x - s * y, o[:, 1].view(shape) + s * x + c * y), dim=-1)


def joint_metrics(traj: torch.Tensor, batch: SceneBatch) -> dict:
    """avgMinFDE, avgMinADE (means over scenes), per-agent minFDE (mean over agents), actorMR and
    the actor collision rate (over agents) of `traj` [A, K, T, 2] on `batch`, as
    src/metrics/joint.rs defines them: an agent's FDE at its last valid step; per world the mean
    over the scene's agents; the best world the one of avgMinFDE; an agent collides when it comes
    within 1 m (strictly) of another counted agent of its scene at the same step in the best world
    (scene frame). Agents without a valid step take no part; scenes without such an agent are not
    counted."""
    valid = batch.valid_mask().bool()
    a_count, k, t, _ = traj.shape
    counted = valid.any(-1)
    step = torch.arange(t).expand(a_count, t)
    last = torch.where(valid, step, torch.full_like(step, -1)).max(-1).values.clamp(min=0)
    err = torch.norm(traj.double() - batch.gt.double().unsqueeze(1), dim=-1)  # [A, K, T]
    fde = err[torch.arange(a_count), :, last]  # [A, K]
    ade = (err * valid.unsqueeze(1)).sum(-1) / valid.sum(-1).clamp(min=1).unsqueeze(-1)
    scene_traj = to_scene_frame(traj, batch.agent_origin, batch.agent_heading)
    offsets = batch.offsets_of_agents()
    sums = dict(fde=0.0, ade=0.0, agent_fde=0.0, misses=0, collisions=0, agents=0, scenes=0)
    for s in range(batch.scene_count):
        rows = torch.arange(int(offsets[s]), int(offsets[s + 1]))
        rows = rows[counted[rows]]
        if rows.numel() == 0:
            continue
        world_fde, world_ade = fde[rows].mean(0), ade[rows].mean(0)
        best = int(world_fde.argmin())
        sums["scenes"] += 1
        sums["fde"] += float(world_fde[best])
        sums["ade"] += float(world_ade.min())
        sums["agent_fde"] += float(fde[rows].min(-1).values.sum())
        sums["misses"] += int((fde[rows, best] > 2.0).sum())
        sums["agents"] += int(rows.numel())
        p = scene_traj[rows, best]  # [n, T, 2]
        d = torch.norm(p.unsqueeze(0) - p.unsqueeze(1), dim=-1)  # [n, n, T]
        d = d + torch.eye(rows.numel(), dtype=d.dtype).unsqueeze(-1) * 1e9
        sums["collisions"] += int((d < COLLISION_THRESHOLD).any(-1).any(-1).sum())
    n, m = max(sums["scenes"], 1), max(sums["agents"], 1)
    return dict(scenes=sums["scenes"], agents=sums["agents"], avg_min_fde=sums["fde"] / n, avg_min_ade=sums["ade"] / n,
                min_fde=sums["agent_fde"] / m, actor_miss_rate=sums["misses"] / m,
                collision_rate=sums["collisions"] / m)
