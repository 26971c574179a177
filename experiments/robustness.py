"""The reference robustness study of the README (figures under docs/figures/robustness/).

    python experiments/robustness.py --out out/robustness [--runs 4096] [--resume]

Same as::

    heli-jax montecarlo --out out/robustness --runs 4096 --u-max 24 --dtype float32 \\
        --sweep 0,0.1,0.2,0.3,0.4,0.5 --sweep-runs 1024 --compare

The paper's gains and controller under the default uncertainty (+-20% uniform on every
plant and hysteresis parameter, initial angles within half the bound) with the 24 V
hardware limit of Section V, 20 s of the paper's trajectory; the failure probability
against the uncertainty level; and the three controllers of the paper on the same
scenarios. Any extra argument is passed on to ``heli-jax montecarlo``.
"""

import heli_jax  # noqa: F401 (first: its Ctrl-C policy, heli_jax.interrupts, covers what follows)

# isort: split

import sys

from heli_jax.cli import main

DEFAULTS = [
    "--runs",
    "4096",
    "--u-max",
    "24",
    "--dtype",
    "float32",
    "--sweep",
    "0,0.1,0.2,0.3,0.4,0.5",
    "--sweep-runs",
    "1024",
    "--compare",
]

if __name__ == "__main__":
    sys.exit(main(["montecarlo", *DEFAULTS, *sys.argv[1:]]))
