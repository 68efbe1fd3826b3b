# Prepares a GPU machine that has Python, jax, flax, optax, orbax, numpy and pytest but
# not the simulator's packages and no network. Source it from the repository root, with
# the wheels of mujoco, mujoco-mjx, jraph, trimesh and tyro (and what they need that the
# machine lacks) in .whl/ (docs/benchmarks.md, "The whole card on one GPU", says which):
#
#   . eval/bench/gpu_setup.sh && python -m eval.bench_all --out results/card
#
# It installs the wheels into a directory of their own (NERP_SITE, default /tmp/site)
# without touching the machine's packages, puts that directory and the repository first
# on PYTHONPATH, and prints the GPU and the versions of what the project imports; its
# status is not 0 when the wheels do not install or a package is still missing.

NERP_SITE=${NERP_SITE:-/tmp/site}
if ! ls .whl/*.whl > /dev/null 2>&1; then
  echo "gpu_setup: no wheels in $PWD/.whl; bring them along (docs/benchmarks.md)" >&2
  return 1 2> /dev/null || exit 1
fi
python3 -m pip install --quiet --no-index --no-deps --no-compile --no-cache-dir \
  --upgrade --target "$NERP_SITE" .whl/*.whl || {
  echo "gpu_setup: installing .whl/*.whl into $NERP_SITE failed" >&2
  return 1 2> /dev/null || exit 1
}
export PYTHONPATH="$NERP_SITE:$PWD" PYTHONUNBUFFERED=1 MUJOCO_GL=egl
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader \
  || echo "gpu_setup: nvidia-smi sees no GPU" >&2
XLA_PYTHON_CLIENT_PREALLOCATE=false python3 - <<'PY'
import importlib
missing = []
for name in ("jax", "flax", "optax", "orbax.checkpoint", "numpy", "scipy", "mujoco",
             "mujoco.mjx", "jraph", "trimesh", "tyro", "tqdm", "matplotlib", "pytest"):
    try:
        module = importlib.import_module(name)
        print(f"{name} {getattr(module, '__version__', '')}".rstrip())
    except Exception as err:  # report every missing package, not just the first
        missing.append(name)
        print(f"{name} MISSING ({type(err).__name__}: {err})")
import jax
print("jax devices:", jax.devices())
if missing:
    raise SystemExit(f"gpu_setup: missing {', '.join(missing)}: add their wheels to .whl")
PY
