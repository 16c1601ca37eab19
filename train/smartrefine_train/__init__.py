"""Training pipeline for the smartrefine engine: the official SmartRefine refinement model in
PyTorch, its losses, data loading, training, export and checkpoint conversion."""

import os

# On a machine shared with other jobs, OpenMP threads that spin while waiting for each other
# make each step several times slower; passive waiting avoids that. It takes effect only when
# this package is imported before torch (as the command-line entry points do).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
