"""Joint weights (docs/joint.md) through `Engine`: on the joint fixture's multi-agent batch (scenes
of 1, 2, 8 and 30 agents) the package's outputs equal `smartrefine refine`'s bit for bit on both
CPU paths, fixed, adaptive under every reduction over agents and under a budget; the fixed run is
the PyTorch reference's within the Rust parity test's tolerance, on the GPU too; a scene's agents iterate
together; and what the library refuses (a scene of more agents than the joint model takes, an
official file with interaction tensors, an unknown family or reduction) is a ValueError naming
the tensor, key or option."""

from __future__ import annotations

import numpy as np
import pytest

import smartrefine as sr
from conftest import FIXTURES, assert_same_outputs, engine, has_gpu, read_safetensors

WEIGHTS = FIXTURES / "joint.weights.safetensors"
SCENES = FIXTURES / "joint.scenes.safetensors"
EXPECTED = FIXTURES / "joint.expected.safetensors"
OFFSETS = [0, 1, 3, 11, 41]
# tests/it/joint_parity.rs (docs/joint.md, "Exactness"): within ATOL + RTOL |ref| per element.
ATOL, RTOL = 5e-4, 1e-4
MAX_JOINT_AGENTS = 64  # docs/joint.md, "Sizes, names, limits"


def cli_refine(cli, tmp_path, device, *args):
    out = tmp_path / f"cli-{device}.safetensors"
    cli("refine", "--weights", WEIGHTS, "--scenes", SCENES, "--device", device, *args, "--out", out)
    return sr.load_outputs(out)


def test_the_engine_knows_joint_weights():
    e = engine(WEIGHTS)
    assert e.config["model"] == "joint"
    assert e.config["parameters"] == 514_558
    assert engine(FIXTURES / "av2.weights.safetensors").config["model"] == "official"
    assert sr.DEFAULT_AGENT_REDUCE == "mean"


@pytest.mark.parametrize("device", ["cpu", "reference"])
def test_fixed_equals_the_binary_and_the_pytorch_reference(cli, tmp_path, device):
    scenes = sr.load_scenes(SCENES)
    got = engine(WEIGHTS, device).refine(scenes, fixed=True)
    assert_same_outputs(got, cli_refine(cli, tmp_path, device, "--fixed"), f"joint fixed {device}")
    assert got["traj"].shape == (41, 6, 60, 2) and (got["iterations"] == 5).all()
    assert_near_the_pytorch_reference(got, device)


def assert_near_the_pytorch_reference(got: dict, device: str) -> None:
    """A fixed run within ATOL + RTOL |ref| of the fixture's PyTorch outputs, edges exact."""
    want, _ = read_safetensors(EXPECTED)
    for name in ("traj", "scale", "pi", "scores"):
        err = np.abs(got[name].astype(np.float64) - want[name]) - RTOL * np.abs(want[name])
        assert err.max() <= ATOL, f"{device} {name}: {err.max()} over the tolerance"
    assert (got["edges"] == want["edges"]).all()


def scene_iterations(out: dict) -> list:
    return [set(out["iterations"][a:b].tolist()) for a, b in zip(OFFSETS[:-1], OFFSETS[1:])]


@pytest.mark.parametrize("reduce", ["mean", "min", "max"])
def test_adaptive_equals_the_binary_per_reduction(cli, tmp_path, reduce):
    scenes = sr.load_scenes(SCENES)
    # Plateau 0 (the paper's rule) with a threshold above every initial score: each scene runs
    # until its reduced score falls, and the reductions differ on the larger scenes.
    options = dict(threshold=1.5, stop_rule="fall", agent_reduce=reduce)
    got = engine(WEIGHTS).refine(scenes, **options)
    want = cli_refine(cli, tmp_path, "cpu", "--threshold", "1.5", "--stop-rule", "fall", "--agent-reduce", reduce)
    assert_same_outputs(got, want, f"adaptive {reduce}")
    assert all(len(its) == 1 for its in scene_iterations(got)), "a scene's agents iterate together"


def test_default_policy_and_budget_equal_the_binary(cli, tmp_path):
    scenes = sr.load_scenes(SCENES)
    assert_same_outputs(engine(WEIGHTS).refine(scenes), cli_refine(cli, tmp_path, "cpu"), "defaults")
    got = engine(WEIGHTS).refine(scenes, budget=2.0)
    assert_same_outputs(got, cli_refine(cli, tmp_path, "cpu", "--budget", "2"), "budget 2")
    assert int(got["iterations"].sum()) <= 2 * 41, "a budget counts agent-iterations"
    assert all(len(its) == 1 for its in scene_iterations(got))


def test_reductions_decide_differently():
    scenes = sr.load_scenes(SCENES)
    runs = {r: engine(WEIGHTS).refine(scenes, threshold=1.5, stop_rule="fall", agent_reduce=r)["iterations"]
            for r in ("mean", "min", "max")}
    assert len({tuple(v.tolist()) for v in runs.values()}) > 1, runs


def many_agents_scene(agents: int) -> dict:
    """One scene of `agents` agents: the fixture's agents (tiled) on the fixture's lane points."""
    arrays, _ = read_safetensors(SCENES)
    rows = np.arange(agents) % 41
    scene = {k: v[rows] for k, v in arrays.items() if k.startswith("agent_") and k != "agent_offsets"}
    scene.update({k: arrays[k][rows] for k in ("embed", "gt", "traj")})
    scene.update({k: v for k, v in arrays.items() if k.startswith("lane_") and k != "lane_offsets"})
    scene["agent_offsets"] = np.array([0, agents], dtype=np.int64)
    scene["lane_offsets"] = np.array([0, arrays["lane_positions"].shape[0]], dtype=np.int64)
    return scene


def test_a_scene_of_too_many_agents_is_refused():
    e = engine(WEIGHTS)
    e.refine(many_agents_scene(MAX_JOINT_AGENTS), max_iterations=1, fixed=True)  # the limit itself runs
    with pytest.raises(ValueError, match=r"agent_offsets.*scene 0 has 65 agents.*at most 64"):
        e.refine(many_agents_scene(MAX_JOINT_AGENTS + 1), fixed=True)
    # The official weights inside refine it agent by agent.
    official, _ = read_safetensors(FIXTURES / "av2.weights.safetensors")
    assert "interact_encoder.0.lin_q.weight" not in official


def test_broken_joint_weights_are_refused():
    tensors, metadata = read_safetensors(WEIGHTS)
    meta = {k: v for k, v in metadata.items() if k in ("num_heads", "r_lo", "r_hi", "radius_decay")}
    assert sr.Engine(tensors, device="cpu", metadata={**meta, "model": "joint"}).config["model"] == "joint"
    with pytest.raises(ValueError, match="interact_encoder"):
        sr.Engine(tensors, device="cpu", metadata=meta)  # official (no `model`) with interaction tensors
    with pytest.raises(ValueError, match="model.*names no model family"):
        sr.Engine(tensors, device="cpu", metadata={**meta, "model": "jointly"})
    missing = {k: v for k, v in tensors.items() if k != "interact_encoder.2.lin_v.bias"}
    with pytest.raises(ValueError, match=r"interact_encoder\.2\.lin_v\.bias"):
        sr.Engine(missing, device="cpu", metadata={**meta, "model": "joint"})
    with pytest.raises(ValueError, match="agent reduction"):
        engine(WEIGHTS).refine(sr.load_scenes(SCENES), agent_reduce="median")


@pytest.mark.skipif(not has_gpu(), reason="no wgpu adapter (or built without the gpu feature)")
def test_the_gpu_runs_joint_weights_within_the_parity_tolerance():
    """The GPU's interaction kernels (docs/joint.md) through `Engine`: the fixed run on the whole
    fixture is the PyTorch reference's within the tolerance, every agent at five iterations."""
    got = engine(WEIGHTS, "gpu").refine(sr.load_scenes(SCENES), fixed=True)
    assert got["traj"].shape == (41, 6, 60, 2) and (got["iterations"] == 5).all()
    assert_near_the_pytorch_reference(got, "gpu")
