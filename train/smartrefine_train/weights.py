"""Weight files: building a model from a safetensors file with official names (bare or with the
Lightning `target_encoder.` prefix), and writing a model's parameters with the metadata the
engine reads."""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from .config import RefineConfig
from .model import RefinementModel

CHECKPOINT_PREFIX = "target_encoder."


def strip_prefix(state: dict) -> dict:
    """Bare `TargetRegion` names, whether or not they carry the checkpoint prefix."""
    return {(n[len(CHECKPOINT_PREFIX) :] if n.startswith(CHECKPOINT_PREFIX) else n): v for n, v in state.items()}


def model_from_state(state: dict, metadata: dict | None = None, **overrides) -> RefinementModel:
    """A model whose sizes follow from `state`'s shapes, with every parameter loaded strictly."""
    state = strip_prefix(state)
    config = RefineConfig.from_state_dict(state, metadata, **overrides)
    model = RefinementModel(config)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise ValueError(f"weights do not fit the model: missing {missing[:5]}, unexpected {unexpected[:5]}")
    for name, value in state.items():
        if tuple(value.shape) != tuple(expected[name].shape):
            raise ValueError(f"{name}: shape {list(value.shape)}, the model needs {list(expected[name].shape)}")
        if not bool(torch.isfinite(value).all()):
            raise ValueError(f"{name}: holds a value that is not finite")
    model.load_state_dict({n: v.to(torch.float32) for n, v in state.items()})
    return model


def read_safetensors(path: str | Path) -> tuple[dict, dict]:
    """All tensors and the metadata of a safetensors file."""
    with safe_open(str(path), framework="pt") as f:
        return {n: f.get_tensor(n) for n in f.keys()}, dict(f.metadata() or {})


def load_model(path: str | Path, **overrides) -> RefinementModel:
    """The model of a weight file: the joint model (`joint.JointModel`) for metadata
    `model = joint`, else the official one."""
    state, metadata = read_safetensors(path)
    if metadata.get("model") == "joint" and not overrides:
        from .joint import joint_from_state

        try:
            return joint_from_state(state, metadata)
        except ValueError as e:
            raise ValueError(f"{path}: {e}") from e
    try:
        return model_from_state(state, metadata, **overrides)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e


def save_model(model: RefinementModel, path: str | Path, metadata: dict | None = None, prefix: str = "") -> None:
    """Writes every parameter under its official name (optionally prefixed) as f32, with the
    model's hyper-parameters and `metadata` (values made strings) as file metadata."""
    tensors = {prefix + n: p.detach().to(torch.float32).contiguous().clone() for n, p in model.state_dict().items()}
    meta = {**model.config.metadata(), **{k: str(v) for k, v in (metadata or {}).items()}}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(path)
