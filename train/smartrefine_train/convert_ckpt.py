"""Converting an official Lightning checkpoint (`.ckpt`, a pickled dict whose `state_dict` holds the
refinement model's tensors under `target_encoder.` names) into engine weights (safetensors).

The checkpoint is unpickled without importing anything it names beyond the tensor rebuilders and
plain containers: other objects it holds (Lightning's hyper-parameter dicts, argparse namespaces,
callback states) become inert stand-ins, so neither Lightning nor the official code is needed
and no code from the file runs.

    python -m smartrefine_train.convert_ckpt epoch=31-step=205951.ckpt official.safetensors [--keep-prefix]
"""

from __future__ import annotations

import argparse
import pickle
import types
from pathlib import Path

import torch

from .weights import CHECKPOINT_PREFIX, model_from_state, save_model

_ALLOWED = {
    ("collections", "OrderedDict"),
    ("torch._utils", "_rebuild_tensor_v2"),
    ("torch._utils", "_rebuild_tensor"),
    ("torch._utils", "_rebuild_parameter"),
    ("torch._utils", "_rebuild_parameter_with_state"),
    ("torch._tensor", "_rebuild_from_type_v2"),
    ("torch", "Size"),
    ("torch", "Tensor"),
    ("torch.nn.parameter", "Parameter"),
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "slice"),
    ("builtins", "complex"),
    ("copyreg", "_reconstructor"),
    ("builtins", "object"),
}


class Opaque(dict):
    """Stand-in for any object of a class the converter does not import; keeps what it was given."""

    origin = "?"

    def __init__(self, *args, **kwargs):
        super().__init__()
        self.args = args

    def __setstate__(self, state):
        self.state = state

    def __call__(self, *args, **kwargs):
        return Opaque(*args)


def _stand_in(module: str, name: str):
    return type(name, (Opaque,), {"origin": f"{module}.{name}"})


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        if module == "torch" and name in {n for n in dir(torch) if isinstance(getattr(torch, n, None), torch.dtype)}:
            return getattr(torch, name)
        return _stand_in(module, name)


_restricted_pickle = types.ModuleType("restricted_pickle")
_restricted_pickle.Unpickler = _Unpickler
_restricted_pickle.load = lambda f, **kw: _Unpickler(f, **kw).load()
_restricted_pickle.__name__ = "pickle"


def read_checkpoint(path: str | Path) -> dict:
    """The checkpoint's top-level dict, unpickled with the restricted loader."""
    try:
        payload = torch.load(str(path), map_location="cpu", weights_only=False, pickle_module=_restricted_pickle)
    except Exception as e:  # torch raises several kinds for broken archives
        raise ValueError(f"{path}: cannot read as a PyTorch checkpoint ({e})") from e
    if not isinstance(payload, dict):
        raise ValueError(f"{path}: holds a {type(payload).__name__}, expected a dict with `state_dict`")
    return payload


def refinement_state(payload: dict, path: str | Path = "checkpoint") -> dict:
    """The `target_encoder.`-prefixed tensors of the checkpoint's `state_dict`, prefix kept."""
    state = payload.get("state_dict")
    if not isinstance(state, dict):
        raise ValueError(f"{path}: has no `state_dict` dict (keys: {sorted(map(str, payload))[:8]})")
    tensors = {n: v for n, v in state.items() if isinstance(n, str) and n.startswith(CHECKPOINT_PREFIX)}
    if not tensors:
        raise ValueError(f"{path}: `state_dict` has no tensor named `{CHECKPOINT_PREFIX}*`")
    bad = [n for n, v in tensors.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise ValueError(f"{path}: {bad[0]} is not a tensor")
    return tensors


def hyper_metadata(payload: dict) -> dict:
    """r_lo / r_hi from the checkpoint's hyper-parameters, when it has them."""
    hyper = payload.get("hyper_parameters")
    values = {}
    if isinstance(hyper, dict):
        items = dict(hyper)
        state = getattr(hyper, "state", None)
        if isinstance(state, dict):
            items.update(state)
        for key in ("r_lo", "r_hi"):
            if isinstance(items.get(key), (int, float)):
                values[key] = str(items[key])
    return values


def convert(path: str | Path, out: str | Path, keep_prefix: bool = False) -> dict:
    payload = read_checkpoint(path)
    prefixed = refinement_state(payload, path)
    metadata = hyper_metadata(payload)
    model = model_from_state(prefixed, metadata)  # checks names and shapes strictly
    provenance = {"converted_from": Path(path).name}
    for key in ("epoch", "global_step"):
        if isinstance(payload.get(key), int):
            provenance[key] = str(payload[key])
    save_model(model, out, provenance, prefix=CHECKPOINT_PREFIX if keep_prefix else "")
    return {**model.config.metadata(), **provenance, "tensors": str(len(prefixed))}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="official Lightning .ckpt")
    p.add_argument("out", help="safetensors file to write")
    p.add_argument("--keep-prefix", action="store_true", help="keep the `target_encoder.` prefix in the names")
    args = p.parse_args(argv)
    print(convert(args.checkpoint, args.out, args.keep_prefix))


if __name__ == "__main__":
    main()
