"""Shared helpers of the package's tests: the repository's fixtures, the `smartrefine` binary the
package is compared with, engines built once per session, and output comparison bit for bit.

The binary is `$SMARTREFINE_BIN`, else `target/release/smartrefine` (built by `cargo build
--release` or `cargo test --release`); tests that compare with it skip when neither exists, unless
`SMARTREFINE_REQUIRE_BIN=1` (CI) makes that a failure.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
from pathlib import Path
from typing import Optional

import numpy as np
import pytest

import smartrefine as sr

REPO = Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures"
AV2_DATA = REPO / "tests" / "data" / "av2"

# (case, weights, scenes) for every fixture the Rust parity tests use.
CASES = [
    ("argo1", FIXTURES / "argo1.weights.safetensors", FIXTURES / "argo1.scenes.safetensors"),
    ("av2", FIXTURES / "av2.weights.safetensors", FIXTURES / "av2.scenes.safetensors"),
    ("bench32", FIXTURES / "bench32.weights.safetensors", FIXTURES / "bench32.scenes.safetensors"),
] + [
    (f"unseen-{n}", FIXTURES / "unseen" / f"{n}.weights.safetensors", FIXTURES / "unseen" / "scenes.safetensors")
    for n in ("n1", "n3", "n5", "n6")
]
OUTPUT_NAMES = ("traj", "scale", "pi", "scores", "iterations", "edges")


def binary() -> Path | None:
    path = Path(os.environ.get("SMARTREFINE_BIN", REPO / "target" / "release" / "smartrefine"))
    return path if path.exists() else None


@pytest.fixture(scope="session")
def cli():
    """Runs the binary with the given arguments; fails the test with its stderr if it fails."""
    path = binary()
    if path is None:
        if os.environ.get("SMARTREFINE_REQUIRE_BIN") == "1":
            pytest.fail("SMARTREFINE_REQUIRE_BIN=1 but the smartrefine binary is missing")
        pytest.skip("the smartrefine binary is not built (cargo build --release)")

    def run(*args):
        done = subprocess.run([str(path), *map(str, args)], capture_output=True, text=True)
        assert done.returncode == 0, f"smartrefine {' '.join(map(str, args))}: {done.stderr}"
        return done.stdout

    return run


_ENGINES: dict = {}


def engine(weights: Path, device: str = "cpu", expected_scenes: Optional[int] = None) -> sr.Engine:
    """One engine per (weights, device, expected scenes) for the whole session (GPU engines
    compile kernels)."""
    key = (str(weights), device, expected_scenes)
    if key not in _ENGINES:
        _ENGINES[key] = sr.Engine(weights, device=device, expected_scenes=expected_scenes)
    return _ENGINES[key]


def has_gpu() -> bool:
    return sr.GPU and bool(sr.adapters())


def assert_same_outputs(got: dict, want: dict, what: str = "") -> None:
    """Every output tensor equal bit for bit (NaN where NaN), same dtype and shape."""
    assert sorted(got) == sorted(OUTPUT_NAMES), what
    for name in OUTPUT_NAMES:
        g, w = np.asarray(got[name]), np.asarray(want[name])
        assert g.dtype == w.dtype and g.shape == w.shape, f"{what} {name}: {g.dtype}{g.shape} vs {w.dtype}{w.shape}"
        assert g.tobytes() == w.tobytes(), f"{what} {name}: differs in {int((g != w).sum())} elements"


REDUCTIONS = {"mean": np.mean, "max": np.max, "min": np.min}


def threshold_between_scores(outputs: dict, reduce: str = sr.DEFAULT_REDUCE) -> float:
    """A threshold halfway between two neighbouring initial scene scores (reduced over the modes
    as `reduce`, by default as the engine reduces them) near the median, as an exact float32,
    so that about half of the scenes skip and none sits close to it."""
    q = np.sort(REDUCTIONS[reduce](outputs["scores"][:, 0, :], axis=1))
    lo, hi = len(q) // 4, max(len(q) * 3 // 4, len(q) // 4 + 1)
    gaps = q[1:] - q[:-1]
    i = lo + int(np.argmax(gaps[lo:hi]))
    return float(np.float32((q[i] + q[i + 1]) / 2))


DTYPES = {"F32": np.float32, "F64": np.float64, "I64": np.int64, "I32": np.int32, "U8": np.uint8, "BOOL": np.bool_}


def read_safetensors(path: Path) -> tuple[dict, dict]:
    """The arrays and metadata of a safetensors file, read with numpy alone."""
    raw = Path(path).read_bytes()
    (size,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + size])
    metadata = header.pop("__metadata__", {})
    body = raw[8 + size :]
    arrays = {}
    for name, entry in header.items():
        start, end = entry["data_offsets"]
        arrays[name] = np.frombuffer(body[start:end], dtype=DTYPES[entry["dtype"]]).reshape(entry["shape"]).copy()
    return arrays, metadata
