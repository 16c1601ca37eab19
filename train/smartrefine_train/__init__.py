"""Training pipeline for the smartrefine engine: the official SmartRefine refinement model in
PyTorch, its losses, data loading, training, export and checkpoint conversion."""
