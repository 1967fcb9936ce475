"""Memory of a 1-hour session (issue 10): peak RSS of the whole pipeline, per stage.

``memory_figures()`` simulates a 10- and a 60-minute ``pinpoint`` survey into a temporary
session directory (each in its own spawned process), then runs
:func:`sweepmap.pipeline.process` on each (all stages to the report) in another fresh spawned
process, and records the peak resident set size of every process and of every stage of the
pipeline. ``memory_section(figures)`` formats them for BENCHMARKS.md.

Peak RSS is the kernel's ``VmHWM`` of ``/proc/self/status``; at every stage change (the
pipeline's progress callback) the child reads it and resets it by writing ``5`` to
``/proc/self/clear_refs`` (Linux >= 4.0), so each stage gets its own peak, and the process
peak is the largest of them. ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` is recorded as
well, but on Linux it carries the pre-``exec`` high-water mark of the fork, i.e. the parent's
RSS at spawn time, into a spawned child, so it is only an upper bound.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

DURATIONS_MIN = (10, 60)
SEED = 1
#: pipeline stages as the progress callback delimits them: ``prior navigation`` is the unaided
#: navigation the markers stage runs as its motion prior; ``calibration`` lasts until that
#: starts, so it includes the markers' template fit on the reference passes; ``navigation``
#: includes writing the marker plots, trajectory and checkpoint; the targets stage's steps
#: have no common prefix (anomalies, classifier, inversion, discrimination)
STAGE_ORDER = (
    "session",
    "calibration",
    "prior navigation",
    "markers",
    "navigation",
    "imaging",
    "targets",
    "report",
)
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


def _status_mib() -> tuple[float, float]:
    """(VmRSS, VmHWM) of this process [MiB], from /proc/self/status."""
    rss = hwm = float("nan")
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) / 1024.0
            elif line.startswith("VmHWM:"):
                hwm = int(line.split()[1]) / 1024.0
    return rss, hwm


def _ru_maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _reset_peak() -> bool:
    """Reset VmHWM to the current RSS; False where the kernel does not allow it."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        return False
    return True


def _stage_of(step: str, current: str) -> str:
    """The pipeline stage a progress step belongs to (see :data:`STAGE_ORDER`)."""
    if step in ("session", "calibration", "report"):
        return step
    for prefix, stage in (("prior", "prior navigation"), ("markers", "markers"),
                          ("navigation", "navigation"), ("imaging", "imaging")):  # fmt: skip
        if step.startswith(prefix):
            return stage
    if current in ("imaging", "targets"):
        return "targets"  # anomalies, classifier, inversion, discrimination, done
    return current


def _simulate_child(minutes: float, out: str, conn: Any) -> None:
    """Spawned: simulate ``minutes`` of the pinpoint preset into ``out`` and report."""
    from sweepmap.sim.scenario import load_scenario
    from sweepmap.sim.simulate import simulate_to

    _, hwm0 = _status_mib()
    t0 = time.perf_counter()
    s = simulate_to(load_scenario("pinpoint", seed=SEED, duration_s=60.0 * minutes), Path(out))
    seconds = time.perf_counter() - t0
    _, hwm = _status_mib()
    size = sum(f.stat().st_size for f in Path(out).rglob("*") if f.is_file())
    conn.send(
        {
            "seconds": seconds,
            "peak_rss_mib": hwm,
            "peak_rss_at_start_mib": hwm0,
            "ru_maxrss_mib": _ru_maxrss_mib(),
            "imu_samples": len(s.imu.time),
            "detector_samples": 0 if s.detector is None else len(s.detector.time),
            "session_mib_on_disk": size / 2**20,
        }
    )
    conn.close()


def _process_child(session: str, out: str, conn: Any) -> None:
    """Spawned: ``sweepmap.pipeline.process`` on ``session``, the peak RSS of every stage."""
    from sweepmap.pipeline import process

    stages: dict[str, dict[str, float]] = {}
    state: dict[str, Any] = {"stage": "start", "t": time.perf_counter(), "ru": _ru_maxrss_mib()}
    can_reset = _reset_peak()
    rss_start, _ = _status_mib()

    def close_stage(now: float) -> None:
        rss, hwm = _status_mib()
        state["ru"] = max(float(state["ru"]), _ru_maxrss_mib())
        name = str(state["stage"])
        entry = stages.setdefault(name, {"peak_rss_mib": 0.0, "seconds": 0.0})
        entry["peak_rss_mib"] = max(entry["peak_rss_mib"], hwm)
        entry["rss_after_mib"] = rss
        entry["seconds"] += now - float(state["t"])
        _reset_peak()

    def say(step: str, fraction: float) -> None:
        stage = (
            "done"
            if step == "done" and state["stage"] == "report"
            else _stage_of(step, str(state["stage"]))
        )
        if stage != state["stage"]:
            now = time.perf_counter()
            close_stage(now)
            state["stage"], state["t"] = stage, now

    t0 = time.perf_counter()
    result = process(Path(session), Path(out), progress=say)
    seconds = time.perf_counter() - t0
    close_stage(time.perf_counter())
    peak = max(v["peak_rss_mib"] for v in stages.values())
    stages.pop("done", None)  # the manifest written after the report
    conn.send(
        {
            "seconds": seconds,
            "peak_rss_mib": peak,
            "rss_at_start_mib": rss_start,
            "ru_maxrss_mib": float(state["ru"]),
            "per_stage_peaks": can_reset,
            "stages": stages,
            "status": {k: str(v).split(":")[0] for k, v in result.stages.items()},
        }
    )
    conn.close()


def _in_child(ctx: Any, target: Callable[..., None], args: tuple[Any, ...]) -> tuple[Any, Any]:
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=target, args=(*args, child))
    proc.start()
    child.close()
    return proc, parent


def _collect(pending: list[tuple[Any, Any]]) -> list[dict[str, Any]]:
    out = []
    for proc, conn in pending:
        try:
            out.append(conn.recv())
        except EOFError:
            proc.join()
            raise RuntimeError(
                f"memory benchmark child {proc.name} died (exit code {proc.exitcode})"
            ) from None
        proc.join()
    return out


def _peer_child(conn: Any) -> None:
    """Spawned: median of 3 timings of 20 SVDs of a 400 x 400 matrix (the peer workload)."""
    a = np.random.default_rng(0).standard_normal((400, 400))
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(20):
            np.linalg.svd(a)
        times.append(time.perf_counter() - t0)
    conn.send({"seconds": float(np.median(times))})
    conn.close()


def memory_figures(durations_min: tuple[int, ...] = DURATIONS_MIN) -> dict[str, Any]:
    """Peak memory of simulating and of processing pinpoint sessions of ``durations_min``.

    The durations' simulations run side by side (one spawned process each), then their
    ``process`` runs side by side (one fresh spawned process each: a process's peak RSS is
    its own, whatever runs beside it). The children run with one BLAS and one numba thread.
    Takes about 3.5 minutes on 2 cores for (10, 60), most of it the 60-minute process
    (about 165 s).

    Returns
    -------
    dict
        ``simulate[min]`` and ``process[min]`` as the children report them, ``growth``
        (60 / 10 min peak ratio, MiB per hour of session, intercept), the parent's RSS
        at spawn time, the peer workload's time and the whole run's time.
    """
    if not os.path.exists("/proc/self/status"):
        raise RuntimeError("the memory benchmark reads /proc/self/status (Linux only)")
    if len(durations_min) < 2:
        raise ValueError(f"durations_min needs two durations to give a growth, not {durations_min}")
    t_all = time.perf_counter()
    ctx = mp.get_context("spawn")
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        with tempfile.TemporaryDirectory(prefix="sweepmap-memory-") as tmp:
            root = Path(tmp)
            parent_rss, _ = _status_mib()
            sims = _collect(
                [_in_child(ctx, _simulate_child, (m, str(root / f"s{m}"))) for m in durations_min]
            )
            procs = _collect(
                [
                    _in_child(ctx, _process_child, (str(root / f"s{m}"), str(root / f"out{m}")))
                    for m in durations_min
                ]
            )
            peer = _collect([_in_child(ctx, _peer_child, ())])[0]["seconds"]
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    lo, hi = min(durations_min), max(durations_min)
    by_min = dict(zip(durations_min, procs, strict=True))
    p_lo, p_hi = by_min[lo]["peak_rss_mib"], by_min[hi]["peak_rss_mib"]
    slope = (p_hi - p_lo) / ((hi - lo) / 60.0)
    stage_growth = {
        st: (by_min[hi]["stages"][st]["peak_rss_mib"] - by_min[lo]["stages"][st]["peak_rss_mib"])
        / ((hi - lo) / 60.0)
        for st in STAGE_ORDER
        if st in by_min[hi]["stages"] and st in by_min[lo]["stages"]
    }
    return {
        "durations_min": list(durations_min),
        "simulate": dict(zip(durations_min, sims, strict=True)),
        "process": by_min,
        "growth": {
            "ratio": p_hi / p_lo,
            "mib_per_hour": slope,
            "intercept_mib": p_lo - slope * lo / 60.0,
            "per_stage_mib_per_hour": stage_growth,
        },
        "parent_rss_at_spawn_mib": parent_rss,
        "peer_seconds": peer,
        "seconds": time.perf_counter() - t_all,
    }


def _verdict(g: dict[str, Any], lo: int, hi: int) -> tuple[str, str]:
    """(value, goal) cells of the growth row: the ratio against the data's, and the slope."""
    ideal = hi / lo
    met = g["ratio"] < 1.0 + 0.25 * (ideal - 1.0)
    if met:
        kind = "far less than proportional, but linear in the session length"
    elif g["ratio"] <= 1.2 * ideal:
        kind = "about proportional to the session length"
    else:
        kind = "faster than the session length"
    value = (
        f"{g['ratio']:.2f}x for {ideal:.0f}x the data: {kind}, "
        f"**{g['mib_per_hour']:.0f} MiB per hour** of session on a fixed "
        f"{g['intercept_mib']:.0f} MiB"
    )
    return value, f"far below {ideal:.0f}x: {'meets' if met else 'FAIL'}"


def memory_section(figures: dict[str, Any]) -> str:
    """The BENCHMARKS.md section of :func:`memory_figures`."""
    durs = [int(d) for d in figures["durations_min"]]
    lo, hi = min(durs), max(durs)
    # JSON round trips turn the int keys into strings
    proc = {int(k): v for k, v in figures["process"].items()}
    sim = {int(k): v for k, v in figures["simulate"].items()}
    g = figures["growth"]
    p_lo, p_hi = proc[lo], proc[hi]
    rows = [
        "| figure | value | goal |",
        "|---|---|---|",
        f"| peak RSS of `sweepmap.pipeline.process` (all stages to the report) on a {hi}-minute "
        f"`pinpoint` session ({sim[hi]['imu_samples']} IMU, {sim[hi]['detector_samples']} "
        f"detector samples) | **{p_hi['peak_rss_mib']:.0f} MiB** | reported |",
        f"| the same on a {lo}-minute session | {p_lo['peak_rss_mib']:.0f} MiB | |",
        "| {} / {} min | {} | {} |".format(hi, lo, *_verdict(g, lo, hi)),
    ]
    peak_stage = max(p_hi["stages"], key=lambda s: p_hi["stages"][s]["peak_rss_mib"])
    for st in STAGE_ORDER:
        if st not in p_hi["stages"] or st not in p_lo["stages"]:
            continue
        a, b = p_lo["stages"][st], p_hi["stages"][st]
        mark = " (the process peak)" if st == peak_stage else ""
        rows.append(
            f"| stage `{st}`: peak RSS {lo} / {hi} min (growth; RSS after the stage; its time) | "
            f"{a['peak_rss_mib']:.0f} / {b['peak_rss_mib']:.0f} MiB{mark} "
            f"({g['per_stage_mib_per_hour'][st]:+.0f} MiB/h; "
            f"{a['rss_after_mib']:.0f} / {b['rss_after_mib']:.0f} MiB; "
            f"{a['seconds']:.1f} / {b['seconds']:.1f} s) | reported |"
        )
    rows += [
        f"| processing time {lo} / {hi} min (one run each; peer 20 SVDs 400 x 400: "
        f"{figures['peer_seconds']:.2f} s) | {p_lo['seconds']:.0f} / {p_hi['seconds']:.0f} s "
        f"(peer ratio {p_lo['seconds'] / figures['peer_seconds']:.0f} / "
        f"{p_hi['seconds'] / figures['peer_seconds']:.0f}) | reported |",
        f"| simulating the {hi}-minute session (`simulate_to`, its own process) | peak RSS "
        f"{sim[hi]['peak_rss_mib']:.0f} MiB, {sim[hi]['seconds']:.0f} s, "
        f"{sim[hi]['session_mib_on_disk']:.0f} MiB on disk ({lo} min: "
        f"{sim[lo]['peak_rss_mib']:.0f} MiB, {sim[lo]['seconds']:.0f} s) | reported |",
        f"| `ru_maxrss` of the {lo} / {hi}-minute process children | "
        f"{p_lo['ru_maxrss_mib']:.0f} / {p_hi['ru_maxrss_mib']:.0f} MiB (parent at spawn "
        f"{figures['parent_rss_at_spawn_mib']:.0f} MiB) | upper bound |",
    ]
    how = (
        'How: `benchmarks/memory_bench.py` simulates `load_scenario("pinpoint", seed='
        f"{SEED}, duration_s=60 * minutes)` (the preset: 2 markers, 3 targets, 3 reference passes, soil) with `sweepmap.sim.simulate.simulate_to` into a "
        "temporary session directory (parquet), one spawned process per duration, then runs "
        "`sweepmap.pipeline.process(session, out, progress=...)` (no calibration file, every "
        "default: session, markers with the unaided prior navigation, navigation, imaging, "
        "targets, report) in a fresh spawned process per duration; the two durations run side "
        "by side, one BLAS and one numba thread each. Peak RSS is the kernel's `VmHWM` "
        "(/proc/self/status); at each stage change seen by the progress callback the child "
        "reads it and resets it (`5` into /proc/self/clear_refs), so each stage has its own "
        "peak and the process peak is the largest; a stage lasts from its first progress "
        "message to the next stage's (`calibration` so includes the markers' template fit on "
        "the reference passes, `navigation` the writing of its plots and files). `ru_maxrss` is also shown, but Linux "
        "carries the fork's pre-exec high-water mark (the parent's RSS) into a spawned child, "
        "so it is only an upper bound. Growth per hour = (peak 60 min - peak 10 min) / "
        f"(50 min). Whole run: {figures['seconds'] / 60:.1f} min."
    )
    return "## Memory of a 1-hour session (issue 10)\n\n" + "\n".join(rows) + "\n\n" + how + "\n"


if __name__ == "__main__":
    import json

    figs = memory_figures()
    print(json.dumps(figs, indent=1, default=float))
    print(memory_section(figs))
