"""Visibility feedback: read-back + pull-up time of a complete 5-level cut (prints JSON).

The seed reported < 1 ms. ``python benchmarks/visibility.py [--backend cuda]``
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    import argparse

    import drjit as dr

    from lfsim import backend
    from lfsim.renderer import PullUp, to_device
    from tests.renderer.octree.test_visibility import random_tree

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", default=None)
    ap.add_argument("--repeats", type=int, default=50)
    args = ap.parse_args()
    m = backend.array_module(args.backend) if args.backend else backend.array_module()
    arrays = random_tree(5, 1.0, 0)
    marks = ((np.arange(arrays.size) % 7) == 0) & arrays.is_leaf()
    plan = PullUp(arrays)
    times = []
    for _ in range(args.repeats):
        dev = to_device(m.UInt8, marks.astype(np.uint8))
        dr.eval(dev)
        dr.sync_thread()
        t = time.perf_counter()
        plan(dev)                                    # read-back (np.asarray) + pull-up
        times.append((time.perf_counter() - t) * 1e3)
    print(json.dumps({"benchmark": "visibility", "backend": backend.current(),
                      "nodes": arrays.size, "median_ms": round(statistics.median(times), 4),
                      "seed_ms": "< 1"}, indent=1))


if __name__ == "__main__":
    main()
