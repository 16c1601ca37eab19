"""Type stubs of the native module (python/src/); the docstrings there say what each call does."""

from os import PathLike
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np

_Path = Union[str, PathLike]
Scenes = Mapping[str, Any]  # arrays or CPU tensors under the scene-batch names, plus scene_ids, metadata
Outputs = Mapping[str, Any]  # traj, scale, pi, scores, iterations, edges

DEFAULT_THRESHOLD: float
DEFAULT_REDUCE: str
DEFAULT_SPLIT: str
DEFAULT_STOP: str
DEFAULT_AGENT_REDUCE: str
GPU: bool
__version__: str

class Engine:
    def __init__(
        self,
        weights: Union[_Path, Mapping[str, Any]],
        device: str = "auto",
        *,
        metadata: Optional[Mapping[str, Any]] = None,
        expected_scenes: Optional[int] = None,
    ) -> None: ...
    @property
    def config(self) -> dict[str, Any]: ...
    def describe(self) -> str: ...
    def refine(
        self,
        scenes: Scenes,
        *,
        threshold: float = ...,
        max_iterations: Optional[int] = None,
        fixed: bool = False,
        score_reduce: str = ...,
        budget: Optional[float] = None,
        budget_split: str = ...,
        stop_rule: str = ...,
        agent_reduce: str = ...,
    ) -> dict[str, np.ndarray]: ...

def load_scenes(path: _Path) -> dict[str, Any]: ...
def save_scenes(scenes: Scenes, path: _Path) -> None: ...
def load_outputs(path: _Path) -> dict[str, np.ndarray]: ...
def save_outputs(outputs: Outputs, path: _Path) -> None: ...
def synth(config: str, scenes: int, seed: int, backbone: str = ...) -> dict[str, Any]: ...
def read_av2(dirs: Union[_Path, Sequence[_Path]], *, backbone: str = ..., strict: bool = False) -> dict[str, Any]: ...
def evaluate(scenes: Scenes, outputs: Optional[Outputs] = None) -> dict[str, Any]: ...
def write_submission(scenes: Scenes, outputs: Optional[Outputs], path: _Path) -> dict[str, int]: ...
def adapters() -> list[str]: ...
