"""Reproduce the paper's Section IV (Fig. 2, Cases 1-3, Fig. 8, metrics table).

Same as ``heli-jax paper --out DIR``:

    python experiments/reproduce_paper.py --out out/paper
"""

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import sys

from heli_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["paper", *sys.argv[1:]]))
