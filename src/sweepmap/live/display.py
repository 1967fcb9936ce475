"""The live display: a rich Live panel on a terminal, one status line per second otherwise."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from rich.table import Table

if TYPE_CHECKING:
    from sweepmap.live.run import LiveRun


def _fmt(v: float, unit: str = "", digits: int = 3) -> str:
    return f"{v:.{digits}f}{unit}" if math.isfinite(v) else "-"


def status_line(run: LiveRun) -> str:
    """One line: time, position and sigma, last fix, signal, alarms, counters, acknowledgement."""
    st = run.processor.state
    d = run.decoder.stats
    parts = [f"t={run.elapsed():.1f}s"]
    if st.waiting_for_hello:
        parts.append("waiting for hello")
    e = st.estimate
    if e is not None:
        p, s = e.position_n, e.position_sd_n
        parts.append(
            f"pos E={p[0]:+.3f} N={p[1]:+.3f} U={p[2]:+.3f} m "
            f"sd={max(s[0], s[1]) * 100:.1f}cm (sample t={e.time:.2f}s)"
        )
    else:
        parts.append("pos -")
    if st.last_fix is not None:
        mid, t, ee, nn = st.last_fix
        parts.append(f"fix {mid}@{t:.2f}s ({ee:+.3f},{nn:+.3f}) n={st.fixes}")
    parts.append(f"|z|={abs(st.signal):.3f}V alarms={run.processor.alarm.count}")
    parts.append(
        f"frames rx={d.frames} badcrc={d.bad_crc} trunc={d.truncated} len={d.wrong_length} "
        f"type={d.unknown_type} value={d.bad_value} ooo={d.out_of_order} dropped={d.dropped}"
    )
    if run.recorder is not None:
        ack = run.recorder.acked
        parts.append("acked " + " ".join(f"{k}#{v}" for k, v in sorted(ack.items())))
    lat = run.latency_summary()
    if lat is not None:
        parts.append(f"latency med={lat[0]:.2f}ms p99={lat[1]:.2f}ms")
    return " | ".join(parts)


def panel(run: LiveRun) -> Table:
    """The rich table of the interactive display."""
    st = run.processor.state
    d = run.decoder.stats
    t = Table(title=f"sweepmap live - {run.source.description}", show_header=False)
    t.add_column("what", style="bold")
    t.add_column("value")
    e = st.estimate
    if st.waiting_for_hello:
        t.add_row("status", "waiting for the hello message (session description)")
    elif e is None:
        t.add_row("status", "aligning (waiting for the end of the first static period)")
    if e is not None:
        p, s = e.position_n, e.position_sd_n
        t.add_row("position E / N / U", f"{p[0]:+.3f}  {p[1]:+.3f}  {p[2]:+.3f} m")
        t.add_row("sigma E / N / U", f"{s[0] * 100:.1f}  {s[1] * 100:.1f}  {s[2] * 100:.1f} cm")
        t.add_row("sample time", f"{e.time:.2f} s (aided to {e.definitive_time:.2f} s)")
    if st.last_fix is not None:
        mid, tf, ee, nn = st.last_fix
        t.add_row(
            "last marker fix", f"{mid} at {tf:.2f} s, ({ee:+.3f}, {nn:+.3f}) m; {st.fixes} fixes"
        )
    else:
        t.add_row("last marker fix", "-")
    al = run.processor.alarm
    t.add_row(
        "detector |z - baseline|",
        f"{al.magnitude:.3f} V (threshold {al.threshold:.3f} V)",
    )
    alarm_text = f"{al.count}"
    if al.active:
        alarm_text += "  [bold red]ALARM[/]"
    elif al.count:
        alarm_text += f" (last at {_fmt(al.last_time, ' s', 2)}, peak {al.last_peak:.3f} V)"
    t.add_row("alarms", alarm_text)
    t.add_row(
        "frames",
        f"received {d.frames}, bad CRC {d.bad_crc}, truncated {d.truncated}, wrong length "
        f"{d.wrong_length}, unknown type {d.unknown_type}, not finite {d.bad_value}, "
        f"out of order {d.out_of_order}, dropped {d.dropped}",
    )
    if run.recorder is not None:
        ack = run.recorder.acked
        t.add_row(
            "recording",
            f"{run.recorder.path}: acked " + ", ".join(f"{k} #{v}" for k, v in sorted(ack.items())),
        )
    lat = run.latency_summary()
    if lat is not None:
        t.add_row("latency", f"median {lat[0]:.2f} ms, p99 {lat[1]:.2f} ms")
    if run.decoder.messages:
        t.add_row("last problem", run.decoder.messages[-1])
    if st.note:
        t.add_row("note", st.note)
    return t
