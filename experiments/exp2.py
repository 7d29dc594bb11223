"""Paper Exp. 2: run it with `python experiments/exp2.py` (see exp2.toml).

A thin script over the same library code as the `stage-twin` command.
"""

import sys

from stage_twin.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "exp2", *sys.argv[1:]]))
