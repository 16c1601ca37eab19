"""Scene files for the multi-agent latency figures of docs/performance.md (`bench --batch 1`).

    python scripts/agents_latency_files.py SCENES OUT_PREFIX

SCENES is a multi-agent batch (`smartrefine synth --agents N`). Writes OUT_PREFIX-densest.safetensors
(its scene with the most agents, alone) and OUT_PREFIX-densest-alone.safetensors (the same agents as
one-agent scenes, each with a copy of the scene's lane points: what `SceneBatch::one_agent_scenes`
makes). With SCENES a one-agent batch (tests/fixtures/bench32.scenes.safetensors), writes
OUT_PREFIX-one-scene.safetensors instead: every agent in one scene over the union of their lanes.
Needs numpy and safetensors (train/requirements.txt brings both). The file metadata is not copied.
"""

import sys

import numpy as np
from safetensors.numpy import load_file, save_file


def densest(t):
    agents, lanes = t["agent_offsets"], t["lane_offsets"]
    s = int(np.argmax(np.diff(agents)))
    a0, a1, l0, l1 = int(agents[s]), int(agents[s + 1]), int(lanes[s]), int(lanes[s + 1])
    total = int(agents[-1])
    out = {}
    for name, v in t.items():
        if name == "agent_offsets":
            out[name] = np.array([0, a1 - a0], dtype=np.int64)
        elif name == "lane_offsets":
            out[name] = np.array([0, l1 - l0], dtype=np.int64)
        elif name.startswith("lane_"):
            out[name] = v[l0:l1].copy()
        elif v.shape and v.shape[0] == total:
            out[name] = v[a0:a1].copy()
        else:
            out[name] = v
    return out


def alone(t):
    """The agents of a one-scene batch `t` as one-agent scenes, each with a copy of its lanes."""
    agents, points = int(t["agent_offsets"][-1]), int(t["lane_offsets"][-1])
    out = {}
    for name, v in t.items():
        if name == "agent_offsets":
            continue
        if name == "lane_offsets":
            out[name] = np.arange(agents + 1, dtype=np.int64) * points
        elif name.startswith("lane_"):
            out[name] = np.concatenate([v] * agents)
        else:
            out[name] = v
    return out


def main(scenes, prefix):
    t = load_file(scenes)
    if "agent_offsets" in t:
        one = densest(t)
        save_file(one, f"{prefix}-densest.safetensors")
        save_file(alone(one), f"{prefix}-densest-alone.safetensors")
        print(f"densest scene: {int(one['agent_offsets'][-1])} agents, "
              f"{int(one['lane_offsets'][-1])} lane points")
    else:
        t["lane_offsets"] = np.array([0, t["lane_positions"].shape[0]], dtype=np.int64)
        t["agent_offsets"] = np.array([0, t["traj"].shape[0]], dtype=np.int64)
        save_file(t, f"{prefix}-one-scene.safetensors")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
