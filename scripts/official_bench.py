"""Times the official SmartRefine implementation on a scene batch, for side-by-side throughput.

The official code is not part of this project: pass a checkout of github.com/opendilab/SmartRefine
(OFFICIAL_DIR) and an environment with torch and torch_geometric. Its `TargetRegion` runs here
exactly as `scripts/side-by-side.sh` runs the engine: one batch, every iteration, no gradients.
`torch_cluster` and `pytorch_lightning` are imported by the official modules but not used on this
path (the radius search there is the per-iteration one, refine_radius = -1), so empty stand-ins
are put on the path when they are not installed. The official `forward` lists the anchor steps only
for 1, 2, 3, 5 and 6 segments (Argoverse 1's T = 30); for other segment counts (Argoverse 2's
N = 4 over T = 60) its failing branch is replaced, at run time and in memory only, by the list the
engine uses, step (s + 1) T / N - 1 of segment s (docs/model.md); the report then says so.

usage: OFFICIAL_DIR=... python scripts/official_bench.py WEIGHTS SCENES THREADS REPEAT [EXPECTED]
Prints one JSON object: ms per batch (median, min, max), scenes/s and, with EXPECTED (an official
output file from tests/fixtures), the largest trajectory difference as a check that it ran right.
"""
import importlib.util
import inspect
import json
import textwrap
import os
import sys
import tempfile
import time


def stand_ins():
    root = tempfile.mkdtemp(prefix="smartrefine-official-")
    for name in ("torch_cluster", "pytorch_lightning"):
        if importlib.util.find_spec(name) is None:
            os.makedirs(os.path.join(root, name))
            with open(os.path.join(root, name, "__init__.py"), "w") as f:
                f.write("def radius(*a, **k):\n    raise NotImplementedError\n")
                f.write("radius_graph = radius\n")
    return root


def with_anchor_steps(cls, steps, segments):
    """`cls` with its forward's missing anchor-step branch replaced by the general rule."""
    source = textwrap.dedent(inspect.getsource(cls.forward))
    if source.count("assert False") != 1:
        sys.exit("the official forward is not the one this script knows (no single 'assert False')")
    idx = [(s + 1) * (steps // segments) - 1 - steps for s in range(segments)]
    scope = dict(vars(sys.modules[cls.__module__]))
    exec(compile(source.replace("assert False", "idx = %r" % idx), "<official forward>", "exec"), scope)
    return type(cls.__name__, (cls,), {"forward": scope["forward"]})


def main():
    weights_path, scenes_path, threads, repeat = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    expected_path = sys.argv[5] if len(sys.argv) > 5 else None
    official = os.environ.get("OFFICIAL_DIR")
    if not official or not os.path.isdir(os.path.join(official, "models")):
        sys.exit("OFFICIAL_DIR must name a checkout of opendilab/SmartRefine (with models/)")
    sys.path[:0] = [official, stand_ins()]
    import torch
    from safetensors.torch import load_file
    from models.target_region import TargetRegion

    torch.set_num_threads(threads)
    w = load_file(weights_path)
    w = {k.removeprefix("target_encoder."): v for k, v in w.items()}
    sc = load_file(scenes_path)
    segments = len({k.split(".")[1] for k in w if k.startswith("target_al_encoder.")})
    steps = segments * w["refine_decoder.0.loc.3.weight"].shape[0] // 2
    iterations = w["pos_embed"].shape[0] - 1
    scenes, modes = sc["traj"].shape[:2]
    patched = segments not in (1, 2, 3, 5, 6)
    if patched:
        TargetRegion = with_anchor_steps(TargetRegion, steps, segments)
    model = TargetRegion(future_steps=steps, num_modes=modes, node_dim=2, edge_dim=2, embed_dim=64,
                         refine_num=iterations, seg_num=segments, refine_radius=-1, r_lo=2, r_hi=10)
    model.load_state_dict(w)
    model.eval()

    class Data(dict):
        __getattr__ = dict.__getitem__

    phi = sc["agent_heading"]
    c, s = torch.cos(phi), torch.sin(phi)
    rot = torch.stack([torch.stack([c, s], -1), torch.stack([-s, c], -1)], -2)
    positions = torch.zeros(scenes, 20, 2)
    positions[:, 19] = sc["agent_origin"]
    off = sc["lane_offsets"].long()
    data = Data(rotate_local=rot, positions=positions, agent_index=torch.arange(scenes),
                rotate_mat=rot.clone(), tar_lane_positions=sc["lane_positions"],
                tar_lane_vectors=sc["lane_vectors"], tar_is_intersections=sc["lane_is_intersection"],
                tar_turn_directions=sc["lane_turn_direction"],
                tar_traffic_controls=sc["lane_traffic_control"],
                tar_lane_points_num=[int(off[i + 1] - off[i]) for i in range(scenes)])
    proposals = sc["traj"].permute(1, 0, 2, 3).reshape(modes * scenes, steps, 2)  # mode-major rows
    embed = sc["embed"].permute(1, 0, 2)

    def run():
        with torch.no_grad():
            return model(data, proposals, embed)

    trajs, _ = run()
    report = {"implementation": "official", "threads": threads, "scenes": scenes,
              "anchor_steps_patched": patched}
    if expected_path:
        final = proposals + sum(t[..., :2].reshape(modes * scenes, steps, 2) for t in trajs)
        final = final.reshape(modes, scenes, steps, 2).permute(1, 0, 2, 3)
        report["max_abs_err_traj"] = (final - load_file(expected_path)["traj"]).abs().max().item()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    times.sort()
    median = times[len(times) // 2]
    report.update(ms_per_batch=median * 1e3, ms_per_batch_min=times[0] * 1e3,
                  ms_per_batch_max=times[-1] * 1e3, scenes_per_sec=scenes / median)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
