"""``make bench``: measure the benchmark figures and write BENCHMARKS.md.

Each figure says what was measured, how, and on what machine. Timings are medians of
repeated runs with a peer measured in the same run, because the machines are shared and noisy.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{cpu}, {os.cpu_count()} cores, {mem:.0f} GiB; Python {platform.python_version()}, "
        f"numpy {np.__version__}; {platform.platform()}"
    )


def _child(code: str) -> dict:
    """Run ``code`` in a fresh single-threaded interpreter; it prints one JSON line."""
    env = dict(
        os.environ,
        OMP_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        NUMBA_NUM_THREADS="1",
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True, cwd=ROOT
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


SIM_CODE = """
import json, os, resource, time
os.sched_setaffinity(0, {{0}})
from sweepmap.sim.scenario import load_scenario
from sweepmap.sim.simulate import simulate
sc = load_scenario("pinpoint", seed={seed}, duration_s={duration}, count_targets={targets})
t0 = time.perf_counter(); s = simulate(sc); t1 = time.perf_counter()
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({{"seconds": t1 - t0, "peak_rss_mib": rss, "imu": len(s.imu.time),
                  "detector": len(s.detector.time), "targets": len(s.truth.targets)}}))
"""

PEER_CODE = """
import json, os, time
import numpy as np
os.sched_setaffinity(0, {0})
rng = np.random.default_rng(0); a = rng.normal(size=(400, 400))
t0 = time.perf_counter()
for _ in range(20): np.linalg.svd(a)
print(json.dumps({"seconds": time.perf_counter() - t0}))
"""


def bench_simulator(repeats: int) -> dict:
    runs, peers = [], []
    for k in range(repeats):
        peers.append(_child(PEER_CODE)["seconds"])
        runs.append(_child(SIM_CODE.format(seed=k, duration=600.0, targets=20 - 3)))
    seconds = [r["seconds"] for r in runs]
    return {
        "median_s": statistics.median(seconds),
        "min_s": min(seconds),
        "max_s": max(seconds),
        "peak_rss_mib": max(r["peak_rss_mib"] for r in runs),
        "repeats": repeats,
        "imu": runs[0]["imu"],
        "detector": runs[0]["detector"],
        "targets": runs[0]["targets"],
        "peer_median_s": statistics.median(peers),
        "ratio_to_peer": statistics.median(seconds) / statistics.median(peers),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", default="BENCHMARKS.md")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print("benchmark: simulate a 10-minute pinpoint session with 20 targets ...", flush=True)
    sim = bench_simulator(args.repeats)
    print(json.dumps(sim, indent=2))
    verdict = "meets" if sim["median_s"] <= 30.0 else "MISSES"
    text = f"""# Benchmarks

Written by `make bench` ({dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC) on: {machine()}.

Timings run in a fresh interpreter pinned to one core (`sched_setaffinity`, BLAS and numba
threads = 1); each is the median of {sim["repeats"]} runs. The peer is a fixed numpy workload
(20 SVDs of a 400 x 400 matrix) timed in the same run, so a figure can be compared across
machines as a ratio.

## Simulator (issue 2, section 7)

| figure | value | goal |
|---|---|---|
| simulate a 10-minute `pinpoint` session, {sim["targets"]} targets (2 markers, 3 reference passes), full rates ({sim["imu"]} IMU + {sim["detector"]} detector + range samples), one core | median **{sim["median_s"]:.1f} s** (min {sim["min_s"]:.1f}, max {sim["max_s"]:.1f}) | <= 30 s: {verdict} |
| its peak memory (max RSS of the process) | {sim["peak_rss_mib"]:.0f} MiB | reported |
| peer workload in the same run | median {sim["peer_median_s"]:.2f} s; simulator / peer = {sim["ratio_to_peer"]:.1f} | |

How: `sweepmap.sim.simulate.simulate(load_scenario("pinpoint", seed=k, duration_s=600,
count_targets=17))` (the preset's 3 targets + 17 random ones), timed with `time.perf_counter`
around the call (scenario loading and Python start-up excluded; writing the files excluded).
"""
    Path(args.out).write_text(text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
