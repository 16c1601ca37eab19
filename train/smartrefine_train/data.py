"""Scene batches as PyTorch tensors: reading the engine's scene-batch safetensors layout
(traj, embed, agent_origin, agent_heading, lane_*, lane_offsets, optional agent_offsets, gt,
gt_valid, prob), checking it, selecting sub-batches and iterating over shuffled mini-batches.

A batch has S scenes and A agents (docs/formats.md): per-agent tensors have A rows, lane points
are stored once per scene (`lane_offsets` [S + 1]), and `agent_offsets` [S + 1] gives each scene
its agents; without it every scene has one agent (A = S). For historical reasons `scenes` is the
row count (A); `scene_count` is S."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Iterator, Optional

import torch
from safetensors import safe_open

FLOAT_FIELDS = ("traj", "embed", "agent_origin", "agent_heading", "lane_positions", "lane_vectors")
LANE_FLAGS = {"lane_is_intersection": 2, "lane_turn_direction": 3, "lane_traffic_control": 2}


class SceneFileError(ValueError):
    """A scene-batch file that cannot be used, naming the file and the tensor."""


@dataclass
class SceneBatch:
    traj: torch.Tensor  # [S, K, T, 2] backbone proposals, agent frame
    embed: torch.Tensor  # [S, K, D]
    agent_origin: torch.Tensor  # [S, 2] scene frame
    agent_heading: torch.Tensor  # [S] radians
    lane_positions: torch.Tensor  # [L, 2] scene frame, scenes concatenated
    lane_vectors: torch.Tensor  # [L, 2]
    lane_is_intersection: torch.Tensor  # [L] int64 0/1
    lane_turn_direction: torch.Tensor  # [L] int64 0/1/2
    lane_traffic_control: torch.Tensor  # [L] int64 0/1
    lane_offsets: torch.Tensor  # [S + 1] int64
    gt: Optional[torch.Tensor] = None  # [S, T, 2] agent frame
    gt_valid: Optional[torch.Tensor] = None  # [S, T] bool
    prob: Optional[torch.Tensor] = None  # [S, K]
    # [S + 1] int64: scene s owns agent rows agent_offsets[s] .. agent_offsets[s + 1]; None: one
    # agent per scene (every row its own scene).
    agent_offsets: Optional[torch.Tensor] = None

    @property
    def scenes(self) -> int:
        """Rows of the per-agent tensors: the agents A (= the scenes of a one-agent batch)."""
        return int(self.traj.shape[0])

    @property
    def agents(self) -> int:
        return int(self.traj.shape[0])

    @property
    def scene_count(self) -> int:
        """S, the scenes (each with its lane points and one or more agents)."""
        return self.agents if self.agent_offsets is None else int(self.agent_offsets.shape[0]) - 1

    @property
    def agent_scene(self) -> torch.Tensor:
        """Scene index of every agent row [A]."""
        if self.agent_offsets is None:
            return torch.arange(self.agents)
        return torch.repeat_interleave(torch.arange(self.scene_count), self.agent_offsets[1:] - self.agent_offsets[:-1])

    def offsets_of_agents(self) -> torch.Tensor:
        """`agent_offsets`, or 0..A for a one-agent batch."""
        return torch.arange(self.agents + 1) if self.agent_offsets is None else self.agent_offsets

    def per_agent(self) -> "SceneBatch":
        """The same agents as a one-agent-per-scene batch: each agent gets its own copy of its
        scene's lane points (what the per-agent model retrieves from). A one-agent batch is
        returned as it is."""
        if self.agent_offsets is None:
            return self
        sizes = (self.lane_offsets[1:] - self.lane_offsets[:-1])[self.agent_scene]
        lane = _ranges(self.lane_offsets[:-1][self.agent_scene], sizes)
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in out:
            if name.startswith("lane_") and name != "lane_offsets":
                out[name] = out[name][lane]
        out["lane_offsets"] = torch.cat((torch.zeros(1, dtype=torch.long), torch.cumsum(sizes, 0)))
        out["agent_offsets"] = None
        return SceneBatch(**out)

    @property
    def modes(self) -> int:
        return int(self.traj.shape[1])

    @property
    def steps(self) -> int:
        return int(self.traj.shape[2])

    @property
    def lane_scene(self) -> torch.Tensor:
        """Scene index of every lane point [L]."""
        sizes = self.lane_offsets[1:] - self.lane_offsets[:-1]
        return torch.repeat_interleave(torch.arange(self.scene_count), sizes)

    def valid_mask(self) -> torch.Tensor:
        """`gt_valid` as bool [S, T], all steps valid when absent."""
        if self.gt_valid is not None:
            return self.gt_valid
        return torch.ones(self.scenes, self.steps, dtype=torch.bool)

    def to(self, dtype: torch.dtype) -> "SceneBatch":
        """The batch with its real-valued tensors in `dtype`."""
        changes = {f: getattr(self, f).to(dtype) for f in FLOAT_FIELDS}
        for f in ("gt", "prob"):
            if getattr(self, f) is not None:
                changes[f] = getattr(self, f).to(dtype)
        return replace(self, **changes)

    def select(self, indices) -> "SceneBatch":
        """A batch of the scenes `indices` (in that order) with all their agents, lane points
        re-packed."""
        idx = torch.as_tensor(indices, dtype=torch.long).reshape(-1)
        if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= self.scene_count):
            raise IndexError(f"scene index out of range 0..{self.scene_count}")
        starts, ends = self.lane_offsets[idx], self.lane_offsets[idx + 1]
        sizes = ends - starts
        offsets = torch.zeros(idx.numel() + 1, dtype=torch.long)
        offsets[1:] = torch.cumsum(sizes, 0)
        lane = _ranges(starts, sizes)
        agent_offsets = None
        rows = idx
        if self.agent_offsets is not None:
            first, counts = self.agent_offsets[idx], self.agent_offsets[idx + 1] - self.agent_offsets[idx]
            rows = _ranges(first, counts)
            agent_offsets = torch.cat((torch.zeros(1, dtype=torch.long), torch.cumsum(counts, 0)))
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None or f.name in ("lane_offsets", "agent_offsets"):
                out[f.name] = value
            elif f.name.startswith("lane_"):
                out[f.name] = value[lane]
            else:
                out[f.name] = value[rows]
        out["lane_offsets"] = offsets
        out["agent_offsets"] = agent_offsets
        return SceneBatch(**out)

    def minibatches(
        self, batch_size: int, generator: Optional[torch.Generator] = None, shuffle: bool = True, start: int = 0
    ) -> Iterator["SceneBatch"]:
        """Sub-batches of `batch_size` scenes covering every scene once (the last may be smaller),
        from the `start`-th sub-batch on (the order is drawn in full either way)."""
        if batch_size < 1:
            raise ValueError("batch_size must be at least 1")
        count = self.scene_count
        order = torch.randperm(count, generator=generator) if shuffle else torch.arange(count)
        for start in range(start * batch_size, count, batch_size):
            yield self.select(order[start : start + batch_size])


def _ranges(starts: torch.Tensor, sizes: torch.Tensor) -> torch.Tensor:
    """The indices starts[i] .. starts[i] + sizes[i] of every i, concatenated."""
    total = int(sizes.sum()) if sizes.numel() else 0
    first = torch.cumsum(sizes, 0) - sizes
    owner = torch.repeat_interleave(torch.arange(sizes.shape[0]), sizes)
    return starts[owner] + torch.arange(total) - first[owner]


def load_scenes(path: str | Path) -> SceneBatch:
    """Reads and checks a scene-batch safetensors file."""
    path = Path(path)
    try:
        handle = safe_open(str(path), framework="pt")
    except Exception as e:  # the library raises several kinds for unreadable files
        raise SceneFileError(f"{path}: cannot read as safetensors ({e})") from e
    with handle as f:
        names = set(f.keys())
        return _checked_batch(path, names, f.get_tensor)


def _checked_batch(path: Path, names: set, get) -> SceneBatch:
    def fail(name, problem):
        raise SceneFileError(f"{path}: tensor {name!r}: {problem}")

    def tensor(name, dtype, ndim):
        if name not in names:
            fail(name, "missing")
        t = get(name)
        if t.dtype not in dtype:
            fail(name, f"dtype {t.dtype}, expected {' or '.join(map(str, dtype))}")
        if t.dim() != ndim:
            fail(name, f"shape {list(t.shape)} has {t.dim()} dimensions, expected {ndim}")
        return t

    f32 = (torch.float32,)
    traj = tensor("traj", f32, 4)
    s, k, t, two = traj.shape
    if two != 2:
        fail("traj", f"shape {list(traj.shape)}, expected [S, K, T, 2]")

    def shaped(name, dtype, shape):
        x = tensor(name, dtype, len(shape))
        if tuple(x.shape) != tuple(shape):
            fail(name, f"shape {list(x.shape)}, expected {list(shape)}")
        return x

    embed = tensor("embed", f32, 3)
    if tuple(embed.shape[:2]) != (s, k):
        fail("embed", f"shape {list(embed.shape)}, expected [{s}, {k}, D]")
    positions = tensor("lane_positions", f32, 2)
    lanes = positions.shape[0]
    if positions.shape[1] != 2:
        fail("lane_positions", f"shape {list(positions.shape)}, expected [L, 2]")
    batch = dict(
        traj=traj,
        embed=embed,
        agent_origin=shaped("agent_origin", f32, (s, 2)),
        agent_heading=shaped("agent_heading", f32, (s,)),
        lane_positions=positions,
        lane_vectors=shaped("lane_vectors", f32, (lanes, 2)),
    )
    for name, values in LANE_FLAGS.items():
        flag = shaped(name, (torch.uint8,), (lanes,)).long()
        if lanes and int(flag.max()) >= values:
            fail(name, f"holds {int(flag.max())}, expected values below {values}")
        batch[name] = flag
    scene_count = s
    if "agent_offsets" in names:
        agents = tensor("agent_offsets", (torch.int64, torch.int32), 1).long()
        if agents.shape[0] < 2 or int(agents[0]) != 0 or int(agents[-1]) != s or bool((agents[1:] <= agents[:-1]).any()):
            fail("agent_offsets", f"must rise strictly from 0 to A = {s} (every scene at least one agent)")
        batch["agent_offsets"] = agents
        scene_count = int(agents.shape[0]) - 1
    offsets = shaped("lane_offsets", (torch.int64, torch.int32), (scene_count + 1,)).long()
    if int(offsets[0]) != 0 or int(offsets[-1]) != lanes or bool((offsets[1:] < offsets[:-1]).any()):
        fail("lane_offsets", f"must rise from 0 to L = {lanes}")
    batch["lane_offsets"] = offsets
    if "gt" in names:
        batch["gt"] = shaped("gt", f32, (s, t, 2))
    if "gt_valid" in names:
        valid = shaped("gt_valid", (torch.uint8,), (s, t))
        if bool((valid > 1).any()):
            fail("gt_valid", "holds values other than 0 and 1")
        batch["gt_valid"] = valid.bool()
    if "prob" in names:
        batch["prob"] = shaped("prob", f32, (s, k))
    for name in FLOAT_FIELDS + ("gt", "prob"):
        if name in batch and not bool(torch.isfinite(batch[name]).all()):
            fail(name, "holds a value that is not finite")
    return SceneBatch(**batch)


def scene_metadata(path: str | Path) -> dict:
    """The string metadata of a scene-batch file (e.g. the generator's config and seed)."""
    with safe_open(str(path), framework="pt") as f:
        return dict(f.metadata() or {})
