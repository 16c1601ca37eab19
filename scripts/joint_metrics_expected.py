"""Writes tests/fixtures/joint_metrics.json: random multi-agent scenes and the joint metrics the
av2 API computes for them (av2.datasets.motion_forecasting.eval.metrics), which
tests/joint_metrics.rs compares with `smartrefine::metrics::joint`.

Run once (numpy and av2 only: `pip install --no-deps av2 numpy` is enough for the metrics):

    python scripts/joint_metrics_expected.py tests/fixtures/joint_metrics.json

The scenes: 1-6 agents each, K = 6 worlds, T = 10 steps, every agent in its own frame (origin
and heading in the scene frame, agents a few metres apart so that predictions collide), some
scenes with unobserved ground-truth steps and one agent with none. Fully observed scenes go
through `compute_world_fde/ade/brier_fde/misses/collisions` as they are; in the others, each
agent's `compute_fde/ade/brier_fde` run on its observed steps and the worlds average them over
agents as `compute_world_*` do (the av2 API has no validity mask; ours is documented in
src/metrics/joint.rs). Collisions: `compute_world_collisions` on the predictions in the scene
frame, of the agents with an observed step, read in the best world (lowest world FDE).
"""

import json
import sys

import numpy as np
from av2.datasets.motion_forecasting.eval import metrics as av2m

K, T = 6, 10
rng = np.random.default_rng(19)


def f32(a):
    return np.asarray(a, dtype=np.float32)


def to_scene(p, origin, heading):
    """Agent-frame points [..., 2] at origin / heading in the scene frame (float64)."""
    c, s = np.cos(np.float64(heading)), np.sin(np.float64(heading))
    x, y = p[..., 0], p[..., 1]
    return np.stack([origin[0] + c * x - s * y, origin[1] + s * x + c * y], axis=-1)


def to_agent(q, origin, heading):
    c, s = np.cos(np.float64(heading)), np.sin(np.float64(heading))
    x, y = q[..., 0] - origin[0], q[..., 1] - origin[1]
    return np.stack([c * x + s * y, -s * x + c * y], axis=-1)


def scene(m, masked):
    origin = f32(rng.uniform(-9.0, 9.0, (m, 2)))
    heading = f32(rng.uniform(-np.pi, np.pi, m))
    steps = rng.normal(0.0, 0.6, (m, K, T, 2)) + np.array([1.0, 0.0])
    traj = f32(np.cumsum(steps, axis=2))
    gt = f32(np.cumsum(rng.normal(0.0, 0.6, (m, T, 2)) + np.array([1.0, 0.0]), axis=1))
    if m >= 2:
        # Agent 1 rides 0.5 m beside agent 0 in every world: a sure collision.
        beside = to_scene(traj[0].astype(np.float64), origin[0], heading[0]) + np.array([0.3, 0.4])
        traj[1] = f32(to_agent(beside, origin[1].astype(np.float64), heading[1]))
    prob = rng.dirichlet(np.ones(K), m).astype(np.float32)
    valid = np.ones((m, T), dtype=bool)
    if masked:
        valid = rng.uniform(size=(m, T)) > 0.3
        valid[0, 0] = True
        if m >= 3:
            valid[m - 1] = False
    return origin, heading, traj, gt, prob, valid


def joint(origin, heading, traj, gt, prob, valid):
    agents = [a for a in range(len(traj)) if valid[a].any()]
    fw = traj.astype(np.float64)[agents]
    g = gt.astype(np.float64)[agents]
    v = valid[agents]
    focal = prob[0].astype(np.float64)
    world_prob = focal / focal.sum()
    if v.all():
        world_fde = av2m.compute_world_fde(fw, g)
        world_ade = av2m.compute_world_ade(fw, g)
        world_brier = av2m.compute_world_brier_fde(fw, g, world_prob)
        misses = av2m.compute_world_misses(fw, g)
    else:
        fdes, ades, briers = [], [], []
        for a in range(len(agents)):
            obs = np.flatnonzero(v[a])
            last = obs[-1]
            fdes.append(av2m.compute_fde(fw[a][:, : last + 1], g[a][: last + 1]))
            ades.append(av2m.compute_ade(fw[a][:, obs], g[a][obs]))
            briers.append(av2m.compute_brier_fde(fw[a][:, : last + 1], g[a][: last + 1], world_prob))
        world_fde = np.stack(fdes).mean(axis=0)
        world_ade = np.stack(ades).mean(axis=0)
        world_brier = np.stack(briers).mean(axis=0)
        misses = np.stack(fdes) > 2.0
    best = int(np.argmin(world_fde))
    in_scene = np.stack(
        [to_scene(fw[i], origin[a].astype(np.float64), heading[a]) for i, a in enumerate(agents)]
    )
    collisions = av2m.compute_world_collisions(in_scene)
    return {
        "world_fde": world_fde.tolist(),
        "world_ade": world_ade.tolist(),
        "world_brier_fde": world_brier.tolist(),
        "best_world": best,
        "agents": len(agents),
        "missed": int(misses[:, best].sum()),
        "collided": int(collisions[:, best].sum()),
    }


def floats(a):
    """float32 values as a JSON array of the shortest decimals that read back as them (a
    placeholder string that `main` unquotes)."""
    values = np.asarray(a, dtype=np.float32).ravel()
    return "@[" + ",".join(np.format_float_positional(x, unique=True, trim="-") for x in values) + "]@"


def main(out):
    counts = [1, 2, 3, 4, 5, 6, 3, 5]
    masked = [False, False, False, True, False, True, True, True]
    offsets, parts, expected = [0], [], []
    for m, mk in zip(counts, masked):
        s = scene(m, mk)
        parts.append(s)
        offsets.append(offsets[-1] + m)
        expected.append(joint(*s))
    cat = lambda i: np.concatenate([p[i] for p in parts])
    origin, heading, traj, gt, prob, valid = (cat(i) for i in range(6))
    n = len(expected)
    agents = sum(e["agents"] for e in expected)
    metrics = {
        "scenes": n,
        "agents": agents,
        "avg_min_fde": sum(e["world_fde"][e["best_world"]] for e in expected) / n,
        "avg_min_ade": sum(min(e["world_ade"]) for e in expected) / n,
        "actor_miss_rate": sum(e["missed"] for e in expected) / agents,
        "avg_brier_min_fde": sum(e["world_brier_fde"][e["best_world"]] for e in expected) / n,
        "actor_collision_rate": sum(e["collided"] for e in expected) / agents,
    }
    data = {
        "modes": K,
        "steps": T,
        "agent_offsets": offsets,
        "traj": floats(traj),
        "prob": floats(prob),
        "gt": floats(gt),
        "gt_valid": valid.astype(int).ravel().tolist(),
        "agent_origin": floats(origin),
        "agent_heading": floats(heading),
        "scenes": expected,
        "metrics": metrics,
    }
    text = json.dumps(data).replace('"@[', "[").replace(']@"', "]")
    with open(out, "w") as f:
        f.write(text + "\n")


if __name__ == "__main__":
    main(sys.argv[1])
