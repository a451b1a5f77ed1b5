"""Streaming read bandwidth of one core and of two cores together (two processes at once), the ceiling of
a memory-bound crowd step on one and two threads. Each process sums a 256 MiB float32 array (numpy, one
thread) for 2 s, both starting at the same instant, and keeps its best pass. Writes reports/bench/bandwidth.md. Run it on a quiet machine:

    .venv/bin/python scripts/bench_bandwidth.py
"""
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def one_pass(start_at: float) -> float:
    """Best pass over 2 s of passes that all begin at the wall-clock time ``start_at`` (so two processes
    overlap for the whole measurement)."""
    a = np.ones(64 * 2**20, dtype=np.float32)
    a.sum()
    time.sleep(max(0.0, start_at - time.time()))
    best, t_end = 0.0, time.time() + 2.0
    while time.time() < t_end:
        t = time.perf_counter()
        a.sum()
        best = max(best, a.nbytes / (time.perf_counter() - t) / 1e9)
    return best


def main() -> int:
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        print(f"{one_pass(float(sys.argv[2])):.2f}")
        return 0
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    child = lambda: [sys.executable, __file__, "--child", f"{time.time() + 3.0:.3f}"]
    load = os.getloadavg()[0]
    single = float(subprocess.run(child(), env=env, capture_output=True, text=True, check=True).stdout)
    at = child()
    procs = [subprocess.Popen(at, env=env, stdout=subprocess.PIPE, text=True) for _ in range(2)]
    pair = [float(p.communicate()[0]) for p in procs]
    cpu = next((l.split(":", 1)[1].strip() for l in Path("/proc/cpuinfo").read_text().splitlines()
                if l.startswith("model name")), "unknown")
    text = (f"# Streaming read bandwidth, one and two cores\n\n"
            f"`python scripts/bench_bandwidth.py` on {cpu}, {os.cpu_count()} cores, load average at start {load:.2f}: "
            f"each process sums a 256 MiB float32 array for 2 s (numpy, one thread; the two start together) and keeps its best pass.\n\n"
            f"| processes | GB/s each | GB/s together | vs one |\n|---:|---:|---:|---:|\n"
            f"| 1 | {single:.1f} | {single:.1f} | 1.00x |\n"
            f"| 2 | {pair[0]:.1f}, {pair[1]:.1f} | {sum(pair):.1f} | {sum(pair) / single:.2f}x |\n\n"
            "A crowd step bound by memory bandwidth on one thread cannot get faster on two than the last column.\n")
    out = ROOT / "reports" / "bench" / "bandwidth.md"
    out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
