"""Writes the joint-model fixture tests/fixtures/joint.{weights,scenes,expected}.safetensors
(docs/joint.md; tests/fixtures/README.md describes the case): av2 sizes (T 60, N 4, K 6, I 5,
D 128), four scenes of 1, 2, 8 and 30 agents that share their scene's lanes and drive close to
each other, random weights with every parameter perturbed (the interaction's out_proj too), and
the outputs of `smartrefine_train.joint.JointModel` in f32 (eval mode, five fixed iterations).

Each scene is drawn from its own seed, redrawn (next seed) until every lane point lies at least
1e-4 m from every anchor's radius (so an f32 engine retrieves the same neighbours) and, in the
scenes of 1, 2 and 8 agents, every pair's best and second-best squared distance in every segment
differ by at least 1e-4 relative (so it finds the same t*). The 30-agent scene has 104,400 such
decisions and no draw keeps them all apart (about 80 per draw come closer than 1e-4): of the first
`--tries-30` draws that keep the lane margin, the one with the fewest decisions closer than 1e-5 is
kept, and `closest_gap` records every decision's gap. The script runs the model in f64 and prints
the f32-vs-f64 differences per tensor (t* included), and the effect of flipping every decision
closer than 1e-4 to its second-best step.

    cd train && venv/bin/python make_joint_fixture.py --out-dir ../tests/fixtures
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch
from safetensors.torch import save_file

from smartrefine_train.config import RefineConfig
from smartrefine_train.data import SceneBatch
from smartrefine_train.joint import JointModel, pair_list, save_joint, to_scene_frame

AGENTS = (1, 2, 8, 30)
PERTURB = 0.05
LANE_MARGIN = 1e-4  # metres from any anchor's radius
PAIR_GAP = 1e-4  # relative, best vs second-best d2 of a segment
DT = 0.1


def make_weights(seed: int) -> JointModel:
    """Official initialisation, then N(0, 0.05) added to every parameter."""
    torch.manual_seed(seed)
    config = RefineConfig.preset("av2", dropout=0.0)
    model = JointModel(config)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * PERTURB)
    return model.eval()


def _lanes(g: torch.Generator, centre: torch.Tensor):
    """A few curved lanes through the scene's centre area (scene frame), about 1.3 m spacing."""
    points, vectors = [], []
    for _ in range(6):
        start = centre + (torch.rand(2, generator=g) - 0.5) * 60
        heading = float(torch.rand(1, generator=g)) * 2 * math.pi
        curvature = float(torch.randn(1, generator=g)) * 0.01
        n = 40 + int(torch.randint(0, 30, (1,), generator=g))
        spacing = 1.0 + 0.6 * float(torch.rand(1, generator=g))
        p, h, lane = start.double(), heading, []
        for _ in range(n + 1):
            lane.append(p.clone())
            p = p + spacing * torch.tensor([math.cos(h), math.sin(h)], dtype=torch.float64)
            h += curvature * spacing
        lane = torch.stack(lane).float()
        points.append(lane[:-1])
        vectors.append(lane[1:] - lane[:-1])
    return torch.cat(points), torch.cat(vectors)


def _proposals(g: torch.Generator, agents: int, modes: int, steps: int) -> torch.Tensor:
    """Agent-frame trajectories [agents, modes, steps, 2]: speed, yaw rate and noisy steps."""
    speed = 2.0 + 12.0 * torch.rand(agents, modes, 1, generator=g)
    accel = torch.randn(agents, modes, 1, generator=g) * 1.0
    yaw = torch.randn(agents, modes, 1, generator=g) * 0.15
    t = torch.arange(1, steps + 1).float() * DT
    v = (speed + accel * t).clamp(min=0.5)
    h = yaw * t + torch.randn(agents, modes, steps, generator=g).cumsum(-1) * 0.01
    step = torch.stack((v * torch.cos(h), v * torch.sin(h)), -1) * DT
    step = step + torch.randn(step.shape, generator=g) * 0.02
    return step.cumsum(-2)


def make_scenes(seeds, config: RefineConfig, agents=AGENTS) -> SceneBatch:
    """One scene per entry of `agents`, scene s drawn from `seeds[s]` alone."""
    k, t, d = config.num_modes, config.future_steps, config.embed_dim
    traj, origin, heading, gt, embed, flags = [], [], [], [], [], []
    lane_p, lane_v, lane_offsets = [], [], [0]
    for n, seed in zip(agents, seeds):
        g = torch.Generator().manual_seed(seed)
        centre = (torch.rand(2, generator=g) - 0.5) * 100
        p, v = _lanes(g, centre)
        lane_p.append(p)
        lane_v.append(v)
        lane_offsets.append(lane_offsets[-1] + p.shape[0])
        # Agents in a square growing with their count, so that neighbours are a few metres apart.
        side = 6.0 + 4.0 * math.sqrt(n)
        origin.append(centre + (torch.rand(n, 2, generator=g) - 0.5) * side)
        heading.append((torch.rand(n, generator=g) - 0.5) * 2 * math.pi)
        traj.append(_proposals(g, n, k, t))
        gt.append(_proposals(g, n, 1, t)[:, 0])
        embed.append(torch.randn(n, k, d, generator=g))
        lanes = p.shape[0]
        flags.append(torch.stack([torch.randint(0, m, (lanes,), generator=g) for m in (2, 3, 2)]))
    flags = torch.cat(flags, dim=1)
    return SceneBatch(
        traj=torch.cat(traj),
        embed=torch.cat(embed),
        agent_origin=torch.cat(origin),
        agent_heading=torch.cat(heading),
        lane_positions=torch.cat(lane_p),
        lane_vectors=torch.cat(lane_v),
        lane_is_intersection=flags[0],
        lane_turn_direction=flags[1],
        lane_traffic_control=flags[2],
        lane_offsets=torch.tensor(lane_offsets),
        gt=torch.cat(gt),
        agent_offsets=torch.tensor([0] + list(torch.tensor(agents).cumsum(0).tolist())),
    )


def margins(model: JointModel, scenes: SceneBatch, out):
    """Per scene, the smallest |distance - radius| of any lane point of an agent's scene to any of
    its anchors (metres), over every iteration, and per decision the relative gap between the
    pair's best and second-best d2 in the segment, [I, N, K, P], both from the f32 run's
    trajectories (evaluated in f64)."""
    c = model.config
    lane_scene = scenes.lane_scene
    query, source = pair_list(scenes.offsets_of_agents())
    length = c.steps_per_segment
    lane_margin = torch.full((scenes.scene_count,), math.inf, dtype=torch.float64)
    gaps = torch.zeros(c.iterations, c.segments, scenes.modes, query.numel(), dtype=torch.float64)
    for i in range(c.iterations):
        y = out.trajs[i].double()  # [A, K, T, 2]
        ys = to_scene_frame(y, scenes.agent_origin, scenes.agent_heading)
        prefix = torch.cat((y.new_zeros(y.shape[0], y.shape[1], 1, 2), y[:, :, :-1]), dim=2)
        length_k = torch.norm(y - prefix, dim=-1).sum(-1)
        radius = (length_k * c.radius_factor(i)).clamp(c.r_lo, c.r_hi)  # [A, K]
        for s in range(c.segments):
            anchor = ys[:, :, c.segment_end(s)]  # [A, K, 2]
            for a in range(scenes.agents):
                lanes = scenes.lane_positions[lane_scene == int(scenes.agent_scene[a])].double()
                if lanes.shape[0]:
                    dist = torch.norm(lanes.unsqueeze(1) - anchor[a].unsqueeze(0), dim=-1)  # [L, K]
                    sc = int(scenes.agent_scene[a])
                    lane_margin[sc] = min(float(lane_margin[sc]), float((dist - radius[a]).abs().min()))
            if query.numel():
                w = ys[:, :, s * length:(s + 1) * length]
                rel = w[source] - w[query]  # [P, K, L, 2]
                d2 = (rel * rel).sum(-1).sort(-1).values
                gaps[i, s] = ((d2[..., 1] - d2[..., 0]) / d2[..., 0]).transpose(0, 1)
    return lane_margin, gaps


def outputs(out) -> dict:
    return {
        "traj": out.trajs[-1],
        "scale": out.scales[-1],
        "pi": out.logits[-1],
        "scores": torch.stack(out.scores, 1),
        "traj_iter": torch.stack(out.trajs, 1),
        "scale_iter": torch.stack(out.scales, 1),
        "pi_iter": torch.stack(out.logits, 1),
        "edges": out.edges.to(torch.int32),
        "closest": out.closest.to(torch.int32),
    }


def scene_tensors(b: SceneBatch) -> dict:
    u8 = torch.uint8
    return {
        "traj": b.traj, "embed": b.embed, "agent_origin": b.agent_origin, "agent_heading": b.agent_heading,
        "lane_positions": b.lane_positions, "lane_vectors": b.lane_vectors,
        "lane_is_intersection": b.lane_is_intersection.to(u8), "lane_turn_direction": b.lane_turn_direction.to(u8),
        "lane_traffic_control": b.lane_traffic_control.to(u8), "lane_offsets": b.lane_offsets.long(),
        "agent_offsets": b.agent_offsets.long(), "gt": b.gt,
    }


def pick_seed(model: JointModel, agents: int, first: int, tries: int, tries_30: int) -> int:
    """The first seed from `first` whose scene of `agents` agents keeps the margins (see the
    module's text; the 30-agent rule for scenes of more than 8 agents)."""
    best = None
    for seed in range(first, first + tries):
        scene = make_scenes([seed], model.config, agents=(agents,))
        with torch.no_grad():
            out = model(scene)
        lane, gaps = margins(model, scene, out)
        close = int((gaps < 1e-5).sum())
        low = float(gaps.min()) if gaps.numel() else math.inf
        print(f"  {agents} agents, seed {seed}: lane margin {float(lane[0]):.2e} m, smallest pair gap {low:.2e}, "
              f"{int((gaps < PAIR_GAP).sum())} of {gaps.numel()} below 1e-4, {close} below 1e-5", flush=True)
        if float(lane[0]) < LANE_MARGIN:
            continue
        if agents <= 8:
            if low >= PAIR_GAP:
                return seed
            continue
        if best is None or close < best[0]:
            best = (close, seed)
        tries_30 -= 1
        if tries_30 == 0:
            return best[1]
    raise SystemExit(f"no seed in {first}..{first + tries} keeps the margins for {agents} agents")


class FlipNearTies:
    """Within the block, every t* whose relative gap is below `gap` takes the second-best step
    instead (to measure what a legitimate flip does to the outputs)."""

    def __init__(self, gap: float):
        self.gap = gap

    def __enter__(self):
        import smartrefine_train.joint as joint

        self.module, self.original = joint, joint.pair_features
        original, gap = self.original, self.gap

        def flipped(scene_traj, origin, rotation, src, dst, start, length):
            window = scene_traj[:, start:start + length].double()
            rel = window.index_select(0, src) - window.index_select(0, dst)
            d2 = (rel * rel).sum(-1)
            order = d2.argsort(dim=1)
            e = torch.arange(src.shape[0])
            near = (d2[e, order[:, 1]] - d2[e, order[:, 0]]) / d2[e, order[:, 0]] < gap
            features, closest = original(scene_traj, origin, rotation, src, dst, start, length)
            if bool(near.any()):
                # Recompute the features of the flipped edges at the second-best step.
                forced = torch.where(near, order[:, 1], closest)
                features = _features_at(scene_traj, origin, rotation, src, dst, start, length, forced)
                closest = forced
            return features, closest

        joint.pair_features = flipped
        return self

    def __exit__(self, *exc):
        self.module.pair_features = self.original


def _features_at(scene_traj, origin, rotation, src, dst, start, length, closest):
    """The pair features of docs/joint.md at the given t* (relative to the segment start)."""
    from smartrefine_train.model import _rotate_rows

    window = scene_traj[:, start:start + length]
    rel = window.index_select(0, src) - window.index_select(0, dst)
    d2 = rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1]
    e = torch.arange(src.shape[0])
    previous = torch.cat((origin.unsqueeze(1), scene_traj[:, :-1]), dim=1)
    step = scene_traj - previous
    at = start + closest
    rot = rotation.index_select(0, dst)
    return torch.cat((_rotate_rows(rel[e, closest], rot), _rotate_rows(step[dst, at], rot),
                      _rotate_rows(step[src, at], rot), torch.sqrt(d2[e, closest]).unsqueeze(-1),
                      (closest.to(scene_traj.dtype) / length).unsqueeze(-1)), dim=-1)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out-dir", required=True)
    p.add_argument("--weight-seed", type=int, default=23)
    p.add_argument("--scene-seed", type=int, default=2300, help="scene s draws from seeds scene-seed + 100 s on")
    p.add_argument("--tries", type=int, default=60)
    p.add_argument("--tries-30", type=int, default=6)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    model = make_weights(args.weight_seed)
    seeds = [pick_seed(model, n, args.scene_seed + 100 * s, args.tries, args.tries_30) for s, n in enumerate(AGENTS)]
    scenes = make_scenes(seeds, model.config)
    with torch.no_grad():
        out = model(scenes)
    lane, gaps = margins(model, scenes, out)
    query, _ = pair_list(scenes.offsets_of_agents())
    pair_scene = scenes.agent_scene[query]
    small = gaps[..., pair_scene < 3]
    print(f"whole batch: lane margins {[f'{float(v):.2e}' for v in lane]} m, smallest gap in the scenes of 1-8 agents "
          f"{float(small.min()):.2e}, {int((gaps < PAIR_GAP).sum())} decisions below 1e-4, "
          f"{int((gaps < 1e-5).sum())} below 1e-5, smallest {float(gaps.min()):.2e}")
    if float(lane.min()) < LANE_MARGIN or float(small.min()) < PAIR_GAP:
        raise SystemExit("the whole batch lost a margin (its last bits differ from the scenes alone); change the seeds")
    with torch.no_grad():
        wide = model.double()(scenes.to(torch.float64))
        model.float()
        no_interaction = JointModel(model.config)
        no_interaction.load_state_dict(model.state_dict())
        for block in no_interaction.interact_encoder:
            block.out_proj.weight.zero_()
        plain = no_interaction.eval()(scenes)
        with FlipNearTies(PAIR_GAP):
            flipped = model(scenes)
    got, ref = outputs(out), outputs(wide)
    print("f32 vs f64 (max |diff|, max |diff| / (5e-4 + 1e-4 |f64|)):")
    report(got, ref)
    print(f"interaction's effect on traj (out_proj zeroed vs not): max {float((plain.trajs[-1] - out.trajs[-1]).abs().max()):.3f} m")
    print(f"flipping the {int((gaps < PAIR_GAP).sum())} decisions below 1e-4 to their second-best step (f32):")
    report(outputs(flipped), {n: v.double() if v.dtype.is_floating_point else v for n, v in got.items()})
    got["closest_gap"] = gaps.to(torch.float32)
    out_dir = Path(args.out_dir)
    meta = {"model_seed": str(args.weight_seed), "scene_seeds": ",".join(map(str, seeds)),
            "source": "train/make_joint_fixture.py"}
    save_joint(model, out_dir / "joint.weights.safetensors", meta)
    save_file({n: v.contiguous() for n, v in scene_tensors(scenes).items()}, str(out_dir / "joint.scenes.safetensors"), metadata=meta)
    save_file({n: v.contiguous() for n, v in got.items()}, str(out_dir / "joint.expected.safetensors"), metadata=meta)
    print(f"wrote {out_dir}/joint.{{weights,scenes,expected}}.safetensors (scene seeds {seeds})")


def report(got: dict, ref: dict) -> None:
    for name, value in got.items():
        if value.dtype.is_floating_point:
            diff = (value.double() - ref[name]).abs()
            ratio = float((diff / (5e-4 + 1e-4 * ref[name].abs())).max())
            print(f"  {name:10s} max |diff| {float(diff.max()):.3e}, worst |diff| / (5e-4 + 1e-4 |ref|) {ratio:.3f}")
        else:
            print(f"  {name:10s} equal: {bool(torch.equal(value, ref[name]))} ({int((value != ref[name]).sum())} differ)")


if __name__ == "__main__":
    main()
