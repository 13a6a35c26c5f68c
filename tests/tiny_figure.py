#!/usr/bin/env python
"""experiments/figures.py with the `horizon` panel (Fig. 2f) cut to its first and last program
(H = 8 and H = 64, reference H = 64), for the figure tests.

Two programs are what a figure's kill and resume needs (one resumed from its checkpoint, one
begun again); each program is two compiles (MPQ(λ) and its MPPI baselines), so the four of the
real panel would double the tests' time for nothing they check.
"""

import dataclasses
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                "experiments"))

import figures  # noqa: E402
from harness import cluster, panels  # noqa: E402

_full = panels.PANELS["horizon"]
panels.PANELS["horizon"] = dataclasses.replace(_full, programs=(_full.programs[0],
                                                                _full.programs[-1]))

if __name__ == "__main__":
    sys.exit(cluster.leave(figures.main()))
