"""SmartRefine trajectory refinement (Zhou et al., CVPR 2024), exact and adaptive, in-process.

The engine is Rust (the repository's `smartrefine` crate); this package calls it on numpy
arrays or PyTorch CPU tensors without writing files:

    import smartrefine
    engine = smartrefine.Engine("weights/argo1-lanes.safetensors", device="cpu")
    scenes = smartrefine.synth("argo1", scenes=64, seed=41)
    outputs = engine.refine(scenes)                # dict of numpy arrays
    print(smartrefine.evaluate(scenes, outputs))   # minADE, minFDE, MR, ...

Scenes and outputs are dicts under the names of the engine's file format (the repository's
README, "File formats"). Bad input raises ValueError naming the tensor and the problem; a device
failure raises RuntimeError. The GIL is released while the engine computes.
"""

from ._native import (
    DEFAULT_AGENT_REDUCE,
    DEFAULT_REDUCE,
    DEFAULT_SPLIT,
    DEFAULT_STOP,
    DEFAULT_THRESHOLD,
    GPU,
    Engine,
    __version__,
    adapters,
    evaluate,
    load_outputs,
    load_scenes,
    read_av2,
    save_outputs,
    save_scenes,
    synth,
    write_submission,
)

__all__ = [
    "DEFAULT_AGENT_REDUCE",
    "DEFAULT_REDUCE",
    "DEFAULT_SPLIT",
    "DEFAULT_STOP",
    "DEFAULT_THRESHOLD",
    "GPU",
    "Engine",
    "__version__",
    "adapters",
    "evaluate",
    "load_outputs",
    "load_scenes",
    "read_av2",
    "save_outputs",
    "save_scenes",
    "synth",
    "write_submission",
]
