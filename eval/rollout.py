"""`python -m eval.rollout`: closed-loop evaluation of NeRP and the paper's baselines.

The command lives in the loop room, `eval.loop.rollout` (its docstring has the examples);
this module keeps the command's name.
"""

from eval.loop.rollout import main

if __name__ == "__main__":
    main()
