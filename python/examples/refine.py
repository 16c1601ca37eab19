"""The README's Python example: 1,000 held-out synthetic argo1 scenes (seed 41, the built-in lanes
backbone's proposals) refined on the CPU by the shipped trained weights with the default adaptive
policy (Algorithm 1); prints the mean iterations and minFDE before and after.
Run it from the repository root: python python/examples/refine.py"""

import smartrefine as sr

scenes = sr.synth("argo1", 1000, 41)  # = smartrefine synth --config argo1 --scenes 1000 --seed 41
engine = sr.Engine("weights/argo1-lanes.safetensors", device="cpu")
outputs = engine.refine(scenes)  # Algorithm 1 with the engine's default threshold and reduction
before, after = sr.evaluate(scenes)["minFDE"], sr.evaluate(scenes, outputs)["minFDE"]
print(f"{engine.describe()}: {outputs['iterations'].mean():.2f} iterations on average")
print(f"minFDE {before:.3f} -> {after:.3f} m")
