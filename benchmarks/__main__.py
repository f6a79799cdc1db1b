"""Every benchmark with a peer, as one table: figure, ours, each peer, ratio, machine.

Run from the repository root: python -m benchmarks

Each row is timed in this process, with the peer side by side (see each bench_*.py for the case
and the peer). Ratios are peer / ours: above 1, ours is faster. The machines are shared and noisy;
quote ratios, and rerun for this machine's figures.

Not in this table, for their run time: benchmarks/bench_sweep.py (the linear-vs-nonlinear study on
1 worker, 2 local workers and 2 Dask workers; ``--quick`` for a 24-trial cut) and
benchmarks/bench_scaling.py.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the benches import paper_case as a sibling


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    return f"{platform.node()} ({cpu}, {os.cpu_count()} cores, Python {platform.python_version()})"


def main() -> None:
    from threadpoolctl import threadpool_limits

    import bench_design
    import bench_hexapod_calibrate
    import bench_hexapod_peer
    import bench_identification
    import bench_kinematics

    rows = []
    with threadpool_limits(1):
        for module in (bench_identification, bench_design, bench_kinematics, bench_hexapod_peer,
                       bench_hexapod_calibrate):
            rows += module.figures()
    print()
    print(f"# benchmarks, {datetime.date.today().isoformat()}, {_machine()}, one BLAS thread")
    print("| figure | ours (s) | peer | peer (s) | peer / ours |")
    print("|---|---|---|---|---|")
    for figure, ours, peers in rows:
        if not peers:
            print(f"| {figure} | {ours:.3f} | — | — | — |")
        for name, t in peers.items():
            print(f"| {figure} | {ours:.3f} | {name} | {t:.3f} | {t / ours:.2f}× |")


if __name__ == "__main__":
    main()
