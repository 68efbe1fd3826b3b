"""Training datasets: generation, the on-disk format and loading.

Usage (`python -m train.data demos --help` lists every flag of a subcommand; the jobs
are `train.data.jobs`):

    python -m train.data demos --num-problems 7000 --objects 5 --out data/demos_train
    python -m train.data demos --split test --num-problems 500 --out data/demos_test
    python -m train.data collision --num-pairs 200000 --out data/collision_train
    python -m train.data collision --split test --num-pairs 10000 --out data/collision_test
    python -m train.data problem_pairs --split test --num-problems 400 --objects 8 \
        --min-objects 4 --out data/problem_pairs_test

Generation is seeded (item i from seed + i), shows a tqdm progress bar, and resumes: run
the same command again after an interruption and it skips finished shards and redoes
the partial one, giving exactly the files of an uninterrupted run. `--workers K`
generates K shards in parallel processes. Demonstrations: each problem is drawn by
`envs.world.problems.generate_problem`, solved by the model-based expert (`envs.expert.solver`,
a shard's problems in lockstep: each round, every problem's candidate placements are
verified in one `envs.physics.settle.settle_scenes` call; `--physics c` is C MuJoCo for
CPUs, `--physics mjx` the jitted, vmapped MJX settle for accelerators, `auto` (the
default) MJX on a GPU or TPU and C otherwise), and
observed by the overhead camera before every move and at the goal (`observer` "c" is
`envs.world.camera.observe_c`, C MuJoCo ray casts with no jit per scene; "mjx" is
`envs.world.camera.observe`, compiled once per scene).

Modules: `train.data.format` (the on-disk format, writing and loading shards),
`train.data.shards` (resumable sharded generation), `train.data.demos` (expert
demonstrations), `train.data.mix` (suite mixtures), `train.data.collision` and
`train.data.problem_pairs` (u_xi's pairs), `train.data.jobs` (the command line).
"""
