"""Sizes and hyper-parameters of the refinement model, and the index and radius rules that follow
from them (docs/model.md, "Sizes and names" and "Iteration")."""

from __future__ import annotations

from dataclasses import dataclass, asdict

HIDDEN = 64
"""Width of every layer of the refinement model (fixed by the official code)."""

PRESETS = {
    # Argoverse 1 horizon: 30 steps, two anchors.
    "argo1": dict(future_steps=30, segments=2),
    # Argoverse 2 horizon: 60 steps, four anchors.
    "av2": dict(future_steps=60, segments=4),
}


@dataclass(frozen=True)
class RefineConfig:
    embed_dim: int = 128  # D, width of the backbone's per-mode embedding
    future_steps: int = 30  # T
    segments: int = 2  # N, one encoder block per anchor
    iterations: int = 5  # I, refinement iterations (pos_embed has I + 1 rows)
    num_modes: int = 6  # K
    num_heads: int = 8
    r_lo: float = 2.0  # smallest retrieval radius, metres
    r_hi: float = 10.0  # largest retrieval radius, metres
    radius_decay: float = 0.8  # radius at iteration 0 as a fraction of the path length
    dropout: float = 0.1  # active only in training mode

    def __post_init__(self):
        problems = []
        if self.segments < 1 or self.future_steps % self.segments != 0:
            problems.append(f"T = {self.future_steps} must be a multiple of N = {self.segments}")
        elif self.future_steps // self.segments < 2:
            problems.append("each segment needs at least 2 steps (T / N >= 2) for its heading")
        if self.iterations < 1:
            problems.append(f"iterations = {self.iterations}, need at least 1")
        if self.num_heads < 1 or HIDDEN % self.num_heads != 0:
            problems.append(f"num_heads = {self.num_heads} must divide {HIDDEN}")
        if not (0 < self.r_lo <= self.r_hi):
            problems.append(f"radii must satisfy 0 < r_lo <= r_hi, got {self.r_lo}, {self.r_hi}")
        if self.embed_dim < 1 or self.num_modes < 1:
            problems.append("embed_dim and num_modes must be positive")
        if problems:
            raise ValueError("invalid refinement config: " + "; ".join(problems))

    @property
    def steps_per_segment(self) -> int:
        return self.future_steps // self.segments

    def segment_end(self, segment: int) -> int:
        """Step index of segment `segment`'s anchor: (s + 1) T / N - 1."""
        return (segment + 1) * self.steps_per_segment - 1

    def radius_factor(self, iteration: int) -> float:
        """Fraction of the path length used as radius at `iteration` (0-based): decay * 0.5^i,
        formed in double precision like the official constants."""
        return self.radius_decay * 0.5**iteration

    def metadata(self) -> dict[str, str]:
        """The hyper-parameters that are not weights, as the engine reads them from a file."""
        return {
            "r_lo": format_number(self.r_lo),
            "r_hi": format_number(self.r_hi),
            "radius_decay": format_number(self.radius_decay),
            "num_heads": str(self.num_heads),
        }

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def preset(name: str, **overrides) -> "RefineConfig":
        if name not in PRESETS:
            raise ValueError(f"unknown config {name!r}; known: {', '.join(sorted(PRESETS))}")
        return RefineConfig(**{**PRESETS[name], **overrides})

    @staticmethod
    def from_state_dict(state: dict, metadata: dict | None = None, **overrides) -> "RefineConfig":
        """Sizes from the weight shapes (docs/model.md), hyper-parameters from string metadata."""
        metadata = metadata or {}

        def need(name):
            if name not in state:
                raise ValueError(f"weights lack {name!r}, which gives the model's sizes")
            return tuple(state[name].shape)

        fc = need("fc_encoder.0.weight")
        if len(fc) != 2 or fc[0] != HIDDEN:
            raise ValueError(f"fc_encoder.0.weight has shape {fc}, expected [{HIDDEN}, D]")
        segments = 0
        while f"target_al_encoder.{segments}.lin_q.weight" in state:
            segments += 1
        if segments == 0:
            raise ValueError("weights have no target_al_encoder.<s> blocks")
        loc_rows = need("refine_decoder.0.loc.3.weight")[0]
        if loc_rows % 2 != 0:
            raise ValueError(f"refine_decoder.0.loc.3.weight has {loc_rows} rows, expected 2 T / N")
        pos = need("pos_embed")
        if len(pos) != 3 or pos[1:] != (1, HIDDEN):
            raise ValueError(f"pos_embed has shape {pos}, expected [I + 1, 1, {HIDDEN}]")

        def number(key, default):
            return float(metadata[key]) if key in metadata else default

        values = dict(
            embed_dim=fc[1],
            segments=segments,
            future_steps=segments * loc_rows // 2,
            iterations=pos[0] - 1,
            num_heads=int(metadata.get("num_heads", 8)),
            r_lo=number("r_lo", 2.0),
            r_hi=number("r_hi", 10.0),
            radius_decay=number("radius_decay", 0.8),
        )
        values.update(overrides)
        return RefineConfig(**values)


def format_number(value: float) -> str:
    """Shortest text for a number, integers without a decimal point ("2", "0.8")."""
    value = float(value)
    return str(int(value)) if value.is_integer() else repr(value)
