#!/usr/bin/env python
"""The README's main job: the smoke benchmark on drawer-open (about 7 minutes on 2 idle CPU cores).

Records correct and failed demonstrations, pretrains Progressor, annotates every frame, plots the
rewards (Rerun + PNG), trains ACT and Progressor-RWR-ACT and rolls them out. Same as
``python scripts/benchmark.py --tasks drawer-open --scale smoke``; extra flags are passed on.
"""

import sys

sys.path.insert(0, __import__("os").path.dirname(__file__))
from benchmark import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["--tasks", "drawer-open", "--scale", "smoke", *sys.argv[1:]]))
