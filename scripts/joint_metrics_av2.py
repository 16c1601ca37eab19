"""Writes tests/fixtures/joint_metrics_av2.json: the joint metrics the av2 API computes for the
scored agents of real Argoverse 2 scenarios, which tests/it/av2_agents.rs compares with what
`smartrefine eval --json` prints for the same batch.

The batch is what `smartrefine av2 --agents scored` writes for tests/data/av2 (every scored agent
with its own lanes-backbone proposals and `prob`); the predictions are those proposals, the world
probabilities the focal agent's `prob` (as `eval` without `--pred` scores them). Each scene goes
through `joint` of scripts/joint_metrics_expected.py: `compute_world_fde/ade/brier_fde/misses`
of the av2 API on the agents' futures and `compute_world_collisions` in the scene frame.

    smartrefine av2 --root tests/data/av2 --agents scored --out /tmp/scored.safetensors
    python scripts/joint_metrics_av2.py /tmp/scored.safetensors tests/fixtures/joint_metrics_av2.json

numpy and av2 only (the safetensors file is read here with numpy).
"""

import json
import os
import struct
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from joint_metrics_expected import joint  # noqa: E402

DTYPES = {"F32": np.float32, "I64": np.int64, "U8": np.uint8, "I32": np.int32}


def read_safetensors(path):
    """{name: array} and the metadata of a safetensors file."""
    with open(path, "rb") as f:
        (size,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(size))
        data = f.read()
    meta = header.pop("__metadata__", {})
    tensors = {}
    for name, t in header.items():
        lo, hi = t["data_offsets"]
        tensors[name] = np.frombuffer(data[lo:hi], dtype=DTYPES[t["dtype"]]).reshape(t["shape"])
    return tensors, meta


def main(scenes_path, out):
    t, meta = read_safetensors(scenes_path)
    ids = json.loads(meta["scene_ids"])
    offsets = t["agent_offsets"].tolist()
    expected = []
    for s in range(len(offsets) - 1):
        a = slice(offsets[s], offsets[s + 1])
        e = joint(t["agent_origin"][a], t["agent_heading"][a], t["traj"][a], t["gt"][a],
                  t["prob"][a], t["gt_valid"][a].astype(bool))
        e["scenario_id"] = ids[offsets[s]]["scenario_id"]
        expected.append(e)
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
    with open(out, "w") as f:
        json.dump({"scenes": expected, "metrics": metrics}, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
