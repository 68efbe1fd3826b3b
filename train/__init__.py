"""Dataset generation (`train.data`), losses and the training loop (`train.main`)."""

import os

# As in eval: hide XLA's warning per program loaded from the compilation cache (before jax
# loads), unless the caller set a level.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
