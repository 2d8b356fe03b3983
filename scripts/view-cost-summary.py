#!/usr/bin/env python3
"""The table of a view-cost run (scripts/view-cost.sh): per variant (no view / a view with one
WebSocket client), medians over the rounds with the range, of the stations' loop lateness, the
master's round trip, the slave's setpoint age, HOLD entries, the view's CPU and frames, and the
host's bare loop beside them.

    python3 scripts/view-cost-summary.py DIR [--json OUT.json]
"""
import json
import statistics
import sys
from pathlib import Path


def load(path):
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def num(path):
    try:
        return float(Path(path).read_text().strip())
    except (OSError, ValueError):
        return None


def med_range(vals, fmt="{:.1f}"):
    vals = [v for v in vals if v is not None]
    if not vals:
        return "-"
    m = statistics.median(vals)
    return f"{fmt.format(m)} ({fmt.format(min(vals))}-{fmt.format(max(vals))})" if len(vals) > 1 else fmt.format(m)


def main():
    args = sys.argv[1:]
    if not args or args[0] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if args else 2
    d = Path(args[0])
    setup = load(d / "setup.json") or {}
    rows = {}
    for run in sorted(d.glob("r*-*")):
        if not run.is_dir():
            continue
        variant = run.name.split("-", 1)[1]
        s, m, probe = load(run / "slave.json"), load(run / "master.json"), load(run / "probe.json")
        if not (s and m):
            print(f"{run.name}: no summaries (see {run}/run.log)", file=sys.stderr)
            continue
        reader = load(run / "reader.json") or {}
        cpu = num(run / "view.cpu_s")
        r = {
            "slave_late_p99": s["loop"]["lateness_us"]["p99"],
            "master_late_p99": m["loop"]["lateness_us"]["p99"],
            "rtt_p50": m["link"]["latency_us"]["p50"],
            "rtt_p99": m["link"]["latency_us"]["p99"],
            "age_p99": s["link"]["latency_us"]["p99"],
            "hold": s["hold"]["entries"],
            "missed": s["loop"].get("missed_deadlines"),
            "view_cpu_pct": None if cpu is None else 100.0 * cpu / (setup.get("duration_s", 20) + 1),
            "fps": reader.get("messages", 0) / reader["seconds"] if reader.get("seconds") else None,
            "kib_per_frame": (reader["bytes"] / reader["messages"] / 1024) if reader.get("messages") else None,
            "probe_p99": ((probe or {}).get("probe") or probe or {}).get("p99_us"),
        }
        rows.setdefault(variant, []).append(r)
    print(f"View cost, commit {setup.get('commit')}, {setup.get('rounds')} round(s) of "
          f"{setup.get('duration_s')} s, started {setup.get('started')}, load before "
          f"{setup.get('load_before')}.\n")
    cols = [
        ("slave loop lateness p99, us", "slave_late_p99", "{:.1f}"),
        ("master loop lateness p99, us", "master_late_p99", "{:.1f}"),
        ("round trip p50, us", "rtt_p50", "{:.0f}"),
        ("round trip p99, us", "rtt_p99", "{:.0f}"),
        ("setpoint age p99, us", "age_p99", "{:.0f}"),
        ("slave missed", "missed", "{:.0f}"),
        ("HOLD entries", "hold", "{:.0f}"),
        ("view CPU, % of one core", "view_cpu_pct", "{:.1f}"),
        ("frames/s to the client", "fps", "{:.1f}"),
        ("KiB per frame", "kib_per_frame", "{:.1f}"),
        ("bare loop p99, us", "probe_p99", "{:.0f}"),
    ]
    print("| variant | " + " | ".join(c[0] for c in cols) + " |")
    print("|---|" + "---|" * len(cols))
    for v in ["none", "view"]:
        if v not in rows:
            continue
        print(f"| {v} | " + " | ".join(med_range([r[k] for r in rows[v]], f) for _, k, f in cols) + " |")
    if "--json" in args:
        Path(args[args.index("--json") + 1]).write_text(json.dumps({"setup": setup, "runs": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
