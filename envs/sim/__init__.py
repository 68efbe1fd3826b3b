"""The simulator's ground floor: the quiet MJX import (mjx_import), full-precision matmuls
(precision), padded batch sizes (batching), compiled programs (programs), canonical MJX
models (mjx_stack), the one cache (cache.CACHE), the MJX patches behind one explicit
`patches.install()`, and the pure MJX runner (runner: `init`, `step_chunk`). It imports
no other subpackage of envs."""
