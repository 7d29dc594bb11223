"""Paper Exp. 1: run it with `python experiments/exp1.py` (see exp1.toml).

A thin script over the same library code as the `stage-twin` command.
"""

import sys

from stage_twin.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "exp1", *sys.argv[1:]]))
