"""Makes the multi-agent official-model fixture, tests/fixtures/agents.{weights,scenes,expected}.

Three scenes of 1, 3 and 6 agents (Argoverse 1 shapes: K = 6, T = 30, N = 2 segments, I = 5,
D = 128), each scene's agents over one shared set of lane points (scene frame), each agent in its
own agent frame (its origin and heading in the scene frame). The official refinement module
(opendilab/SmartRefine `TargetRegion`, eval mode, fixed iterations, no gradients) runs ONCE PER
AGENT, each agent as a one-agent scene with its scene's lanes: what the engine must reproduce when
it refines the agents of a multi-agent batch agent by agent. The weights are the official
initialisation with N(0, 0.05) added to every parameter, as for the other cases.

Retrieval is a strict `distance < radius` test in f32: the case is drawn again (next seed) until no
lane point lies within 1e-4 m of any anchor's radius, so an f32 engine gets the official
neighbour counts exactly (`edges`).

The official code is not part of this project: pass a checkout of github.com/opendilab/SmartRefine
(OFFICIAL_DIR) and an environment with torch and torch_geometric; `torch_cluster` and
`pytorch_lightning` get the stand-ins of scripts/official_bench.py.

usage: OFFICIAL_DIR=... python scripts/make_agents_fixture.py [OUT_DIR]   (default tests/fixtures)
       OFFICIAL_DIR=... python scripts/make_agents_fixture.py --check CASE
The second form runs this script's official runner on an existing one-agent case (for example
argo1) and prints how far it is from that case's expected file (a check of the runner itself).
"""
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from official_bench import stand_ins  # noqa: E402

MODES, STEPS, SEGMENTS, ITERATIONS, EMBED = 6, 30, 2, 5, 128
AGENTS_PER_SCENE = [1, 3, 6]
MARGIN = 1e-4
RADIUS_DECAY = [0.8, 0.8 / 2, 0.8 / 4, 0.8 / 8, 0.8 / 16]  # the official refine_radius = -1
R_LO, R_HI = 2.0, 10.0
ANCHOR_STEPS = [-16, -1]  # the official segment ends for seg_num = 2


def official_model(torch, weights=None, seed=0):
    """The official TargetRegion, with `weights` or freshly initialised and perturbed."""
    from models.target_region import TargetRegion

    torch.manual_seed(seed)
    model = TargetRegion(future_steps=STEPS, num_modes=MODES, node_dim=2, edge_dim=2, embed_dim=64,
                         refine_num=ITERATIONS, seg_num=SEGMENTS, refine_radius=-1, r_lo=2, r_hi=10)
    if weights is None:
        with torch.no_grad():
            for p in model.parameters():
                p.add_(torch.randn_like(p) * 0.05)
    else:
        model.load_state_dict({k.removeprefix("target_encoder."): v for k, v in weights.items()})
    return model.eval()


def rotation(torch, heading):
    c, s = torch.cos(heading), torch.sin(heading)
    return torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)


def refine_one(torch, model, agent, lanes):
    """The official module on one agent as a one-agent scene: the tensors of one row of
    `<case>.expected`. `agent`: traj [K, T, 2], embed [K, D], origin [2], heading []; `lanes`:
    positions, vectors, is_intersection, turn_direction, traffic_control of its scene."""

    class Data(dict):
        __getattr__ = dict.__getitem__

    rot = rotation(torch, agent["heading"].reshape(1))
    positions = torch.zeros(1, 20, 2)
    positions[0, 19] = agent["origin"]
    data = Data(rotate_local=rot, positions=positions, agent_index=torch.arange(1),
                rotate_mat=rot.clone(), tar_lane_positions=lanes["positions"],
                tar_lane_vectors=lanes["vectors"], tar_is_intersections=lanes["is_intersection"],
                tar_turn_directions=lanes["turn_direction"],
                tar_traffic_controls=lanes["traffic_control"],
                tar_lane_points_num=[lanes["positions"].shape[0]])
    edges = []

    def count(_module, _args, kwargs):
        edges.append(torch.bincount(kwargs["edge_index"][1], minlength=MODES)[:MODES])

    hooks = [m.register_forward_pre_hook(count, with_kwargs=True) for m in model.target_al_encoder]
    try:
        with torch.no_grad():
            trajs, (pis, scores) = model(data, agent["traj"].clone(), agent["embed"].unsqueeze(1))
    finally:
        for h in hooks:
            h.remove()
    # The official loop: y_{i+1} = y_i + delta_i (mode-major rows, one scene).
    traj_iter = [agent["traj"]]
    for delta in trajs:
        traj_iter.append(traj_iter[-1] + delta.reshape(MODES, STEPS, 4)[..., :2])
    return {
        "traj": traj_iter[-1],
        "scale": trajs[-1].reshape(MODES, STEPS, 4)[..., 2:],
        "pi": pis[-1].reshape(MODES),
        "scores": torch.stack([s.reshape(MODES) for s in scores]),
        "traj_iter": torch.stack(traj_iter),
        "scale_iter": torch.stack([t.reshape(MODES, STEPS, 4)[..., 2:] for t in trajs]),
        "pi_iter": torch.stack([p.reshape(MODES) for p in pis]),
        "edges": torch.stack(edges).reshape(ITERATIONS, SEGMENTS, MODES).to(torch.int32),
    }


def closest_to_radius(torch, agent, lanes, traj_iter):
    """The smallest | |lane point - anchor| - radius | over every anchor of every iteration, in
    the official f32 arithmetic (inf without lane points)."""
    if lanes["positions"].shape[0] == 0:
        return math.inf
    rot = rotation(torch, agent["heading"].reshape(1)).repeat(MODES, 1, 1)
    origin = agent["origin"].reshape(1, 2).repeat(MODES, 1)
    worst = math.inf
    for i in range(ITERATIONS):
        y = traj_iter[i]
        scene = torch.bmm(y, rot) + origin.unsqueeze(1)
        prefix = torch.cat((torch.zeros(MODES, 1, 2), y[:, :-1]), dim=1)
        radius = (torch.norm(y - prefix, dim=-1).sum(-1) * RADIUS_DECAY[i]).clamp(R_LO, R_HI)
        for step in ANCHOR_STEPS:
            d = torch.norm(lanes["positions"].unsqueeze(0) - scene[:, step].unsqueeze(1), p=2, dim=-1)
            worst = min(worst, (d - radius.unsqueeze(1)).abs().min().item())
    return worst


def draw_case(torch, seed):
    """Scenes: lane polylines in the scene frame, agents on them heading along their lane."""
    g = torch.Generator().manual_seed(seed)

    def uniform(lo, hi, *shape):
        return lo + (hi - lo) * torch.rand(*shape, generator=g)

    scenes = []
    for s, count in enumerate(AGENTS_PER_SCENE):
        centre = uniform(-60, 60, 2)
        lines = []
        for _ in range(4 + s):
            start = centre + uniform(-25, 25, 2)
            heading = uniform(-math.pi, math.pi, 1)
            curvature = uniform(-0.03, 0.03, 1)
            points = int(uniform(40, 70, 1).item())
            spacing = uniform(1.0, 1.8, 1)
            angles = heading + curvature * spacing * torch.arange(points)
            steps = spacing * torch.stack([torch.cos(angles), torch.sin(angles)], -1)
            line = start + torch.cumsum(steps, 0)
            lines.append(line)
        positions = torch.cat([line[:-1] for line in lines])
        vectors = torch.cat([line[1:] - line[:-1] for line in lines])
        n = positions.shape[0]
        lanes = {
            "positions": positions.float(),
            "vectors": vectors.float(),
            "is_intersection": (torch.rand(n, generator=g) < 0.2).to(torch.uint8),
            "turn_direction": torch.randint(0, 3, (n,), generator=g).to(torch.uint8),
            "traffic_control": (torch.rand(n, generator=g) < 0.3).to(torch.uint8),
        }
        agents = []
        for a in range(count):
            line = lines[int(torch.randint(0, len(lines), (1,), generator=g))]
            j = int(torch.randint(5, line.shape[0] - 5, (1,), generator=g))
            d = line[j + 1] - line[j]
            origin = line[j] + uniform(-1.5, 1.5, 2)
            heading = torch.atan2(d[1], d[0]) + uniform(-0.2, 0.2, 1)[0]
            if s == 2 and a == count - 1:
                origin = centre + 400.0  # far from every lane point: retrieves nothing
            speed = uniform(2, 14, MODES, 1)
            yaw = uniform(-0.15, 0.15, MODES, 1)
            t = 0.1 * torch.arange(1, STEPS + 1).float()
            theta = yaw * t
            x = torch.cumsum(speed * 0.1 * torch.cos(theta), -1)
            y = torch.cumsum(speed * 0.1 * torch.sin(theta), -1)
            traj = torch.stack([x, y], -1) + 0.05 * torch.randn(MODES, STEPS, 2, generator=g)
            gt = traj[0] + 0.3 * torch.randn(STEPS, 2, generator=g)
            agents.append({
                "traj": traj.float(),
                "embed": torch.randn(MODES, EMBED, generator=g),
                "origin": origin.float(),
                "heading": heading.float(),
                "gt": gt.float(),
            })
        scenes.append((agents, lanes))
    return scenes


def concat_rows(torch, rows):
    return {k: torch.stack([r[k] for r in rows]).contiguous() for k in rows[0]}


def make(torch, out_dir):
    from safetensors.torch import save_file

    model = official_model(torch, seed=19)
    for seed in range(19, 119):
        scenes = draw_case(torch, seed)
        rows, worst = [], math.inf
        for agents, lanes in scenes:
            for agent in agents:
                row = refine_one(torch, model, agent, lanes)
                worst = min(worst, closest_to_radius(torch, agent, lanes, row["traj_iter"]))
                rows.append(row)
        if worst >= MARGIN:
            break
        print(f"seed {seed}: a lane point {worst:.2e} m from an anchor's radius; drawing again")
    else:
        sys.exit("no seed kept every lane point 1e-4 m from the radii")
    agents = [a for agents, _ in scenes for a in agents]
    lanes = [l for _, l in scenes]
    lane_offsets = [0]
    agent_offsets = [0]
    for (a, l) in scenes:
        lane_offsets.append(lane_offsets[-1] + l["positions"].shape[0])
        agent_offsets.append(agent_offsets[-1] + len(a))
    batch = {
        "traj": torch.stack([a["traj"] for a in agents]),
        "embed": torch.stack([a["embed"] for a in agents]),
        "agent_origin": torch.stack([a["origin"] for a in agents]),
        "agent_heading": torch.stack([a["heading"] for a in agents]),
        "gt": torch.stack([a["gt"] for a in agents]),
        "lane_positions": torch.cat([l["positions"] for l in lanes]),
        "lane_vectors": torch.cat([l["vectors"] for l in lanes]),
        "lane_is_intersection": torch.cat([l["is_intersection"] for l in lanes]),
        "lane_turn_direction": torch.cat([l["turn_direction"] for l in lanes]),
        "lane_traffic_control": torch.cat([l["traffic_control"] for l in lanes]),
        "lane_offsets": torch.tensor(lane_offsets, dtype=torch.int64),
        "agent_offsets": torch.tensor(agent_offsets, dtype=torch.int64),
    }
    weights = {k: v.contiguous() for k, v in model.state_dict().items()}
    meta = {"r_lo": "2", "r_hi": "10", "radius_decay": "0.8"}
    save_file(weights, os.path.join(out_dir, "agents.weights.safetensors"), metadata=meta)
    save_file({k: v.contiguous() for k, v in batch.items()},
              os.path.join(out_dir, "agents.scenes.safetensors"))
    save_file(concat_rows(torch, rows), os.path.join(out_dir, "agents.expected.safetensors"))
    counts = concat_rows(torch, rows)["edges"].sum(dim=(1, 2, 3)).tolist()
    print(f"seed {seed}: agents per scene {AGENTS_PER_SCENE}, lane points per scene "
          f"{[l['positions'].shape[0] for l in lanes]}, closest lane point to a radius "
          f"{worst:.2e} m, neighbours per agent {counts}")


def check(torch, case):
    """This runner on the one-agent case `case`, against its expected file."""
    from safetensors.torch import load_file

    fixtures = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures")
    model = official_model(torch, load_file(os.path.join(fixtures, f"{case}.weights.safetensors")))
    sc = load_file(os.path.join(fixtures, f"{case}.scenes.safetensors"))
    expected = load_file(os.path.join(fixtures, f"{case}.expected.safetensors"))
    off = sc["lane_offsets"].tolist()
    rows = []
    for s in range(sc["traj"].shape[0]):
        part = slice(off[s], off[s + 1])
        lanes = {k.removeprefix("lane_"): v[part] for k, v in sc.items() if k.startswith("lane_")}
        agent = {"traj": sc["traj"][s], "embed": sc["embed"][s], "origin": sc["agent_origin"][s],
                 "heading": sc["agent_heading"][s]}
        rows.append(refine_one(torch, model, agent, lanes))
    got = concat_rows(torch, rows)
    for name, want in expected.items():
        diff = (got[name].double() - want.double()).abs().max().item()
        print(f"{case} {name}: largest difference {diff:.3g}")


def main():
    official = os.environ.get("OFFICIAL_DIR")
    if not official or not os.path.isdir(os.path.join(official, "models")):
        sys.exit("OFFICIAL_DIR must name a checkout of opendilab/SmartRefine (with models/)")
    sys.path[:0] = [official, stand_ins()]
    import torch

    torch.set_num_threads(1)
    if len(sys.argv) > 2 and sys.argv[1] == "--check":
        check(torch, sys.argv[2])
    else:
        out = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
            os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures")
        make(torch, out)


if __name__ == "__main__":
    main()
