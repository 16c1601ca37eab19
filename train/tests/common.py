"""Shared test helpers: fixture paths and loading."""

import sys
from pathlib import Path

import torch

TRAIN_DIR = Path(__file__).resolve().parents[1]
REPO = TRAIN_DIR.parent
FIXTURES = REPO / "tests" / "fixtures"
if str(TRAIN_DIR) not in sys.path:
    sys.path.insert(0, str(TRAIN_DIR))

torch.set_num_threads(1)  # quickest on a shared 2-core machine; results are the same with 2

from smartrefine_train.data import load_scenes  # noqa: E402
from smartrefine_train.weights import load_model, read_safetensors  # noqa: E402


def fixture(case: str):
    """(model in eval mode, scenes, expected tensors) of an official fixture case."""
    model = load_model(FIXTURES / f"{case}.weights.safetensors").eval()
    scenes = load_scenes(FIXTURES / f"{case}.scenes.safetensors")
    expected, _ = read_safetensors(FIXTURES / f"{case}.expected.safetensors")
    return model, scenes, expected


def outputs(out) -> dict:
    """A model output in the layout of `<case>.expected.safetensors`."""
    return {
        "traj": out.trajs[-1],
        "scale": out.scales[-1],
        "pi": out.logits[-1],
        "scores": torch.stack(out.scores, 1),
        "traj_iter": torch.stack(out.trajs, 1),
        "scale_iter": torch.stack(out.scales, 1),
        "pi_iter": torch.stack(out.logits, 1),
    }
