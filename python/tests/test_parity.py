"""`Engine.refine` against `smartrefine refine`: on every fixture, fixed and adaptive, the package's
outputs equal the binary's output file bit for bit (the arrays, and the file `save_outputs` writes
byte for byte), on the fused CPU path and, where a wgpu adapter exists, on the GPU (the argo1
fixture only: a software adapter compiles the GPU kernels slowly, and the Rust GPU tests have
already compiled them for these weights into Mesa's shader cache). On the GPU the package's engine
is told the job's size, as the binary knows it from the file (`expected_scenes`), so both run the
same kernels."""

from __future__ import annotations

import pytest

import smartrefine as sr
from conftest import CASES, FIXTURES, assert_same_outputs, engine, has_gpu, threshold_between_scores


def refine_both(cli, tmp_path, weights, scenes_path, device, **options):
    """(package outputs, binary outputs, package file bytes, binary file bytes)."""
    args = ["refine", "--weights", weights, "--scenes", scenes_path, "--device", device]
    if options.get("fixed"):
        args.append("--fixed")
    if "threshold" in options:
        args += ["--threshold", repr(options["threshold"])]
    if "budget" in options:
        args += ["--budget", repr(options["budget"])]
    cli(*args, "--out", tmp_path / "cli.safetensors")
    batch = sr.load_scenes(scenes_path)
    scenes = len(batch["lane_offsets"]) - 1
    got = engine(weights, device, expected_scenes=scenes).refine(batch, **options)
    sr.save_outputs(got, tmp_path / "py.safetensors")
    want = sr.load_outputs(tmp_path / "cli.safetensors")
    return got, want, (tmp_path / "py.safetensors").read_bytes(), (tmp_path / "cli.safetensors").read_bytes()


@pytest.mark.parametrize("case,weights,scenes", CASES, ids=[c[0] for c in CASES])
def test_fixed_equals_the_binary(cli, tmp_path, case, weights, scenes):
    got, want, got_file, want_file = refine_both(cli, tmp_path, weights, scenes, "cpu", fixed=True)
    assert_same_outputs(got, want, case)
    assert got_file == want_file, f"{case}: the files differ"
    assert (got["iterations"] == engine(weights).config["iterations"]).all()


@pytest.mark.parametrize("case,weights,scenes", CASES, ids=[c[0] for c in CASES])
def test_adaptive_equals_the_binary(cli, tmp_path, case, weights, scenes):
    fixed = engine(weights).refine(sr.load_scenes(scenes), fixed=True)
    threshold = threshold_between_scores(fixed)
    got, want, got_file, want_file = refine_both(cli, tmp_path, weights, scenes, "cpu", threshold=threshold)
    assert_same_outputs(got, want, f"{case} threshold {threshold}")
    assert got_file == want_file
    assert (got["iterations"] == 0).any(), "some scenes skip"
    assert (got["iterations"] > 0).any(), "some scenes refine"


def test_default_schedule_and_budget_equal_the_binary(cli, tmp_path):
    _, weights, scenes = CASES[2]  # bench32
    got, want, _, _ = refine_both(cli, tmp_path, weights, scenes, "cpu")
    assert_same_outputs(got, want, "defaults")
    got, want, _, _ = refine_both(cli, tmp_path, weights, scenes, "cpu", budget=1.5)
    assert_same_outputs(got, want, "budget 1.5")
    assert got["iterations"].sum() <= int(1.5 * len(got["iterations"]))


gpu = pytest.mark.skipif(not has_gpu(), reason="no wgpu adapter (or built without the gpu feature)")


@gpu
@pytest.mark.parametrize("fixed", [True, False], ids=["fixed", "adaptive"])
def test_gpu_equals_the_binary(cli, tmp_path, fixed):
    weights, scenes = FIXTURES / "argo1.weights.safetensors", FIXTURES / "argo1.scenes.safetensors"
    options = {"fixed": True} if fixed else {"threshold": threshold_between_scores(
        engine(weights).refine(sr.load_scenes(scenes), fixed=True))}
    got, want, got_file, want_file = refine_both(cli, tmp_path, weights, scenes, "gpu", **options)
    assert engine(weights, "gpu").describe().startswith("gpu")
    assert_same_outputs(got, want, f"gpu {options}")
    assert got_file == want_file
