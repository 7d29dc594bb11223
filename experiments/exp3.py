"""Paper Exp. 3: run it with `python experiments/exp3.py` (see exp3.toml).

A thin script over the same library code as the `stage-twin` command.
"""

import sys

from stage_twin.cli import main

if __name__ == "__main__":
    sys.exit(main(["experiment", "exp3", *sys.argv[1:]]))
