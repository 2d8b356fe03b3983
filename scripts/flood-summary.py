#!/usr/bin/env python3
"""The table of a flood matrix (scripts/flood-matrix.sh): medians and ranges over the rounds,
per profile and flood rate, with the host's bare 1 kHz loop (the probe) beside it.

    python3 scripts/flood-summary.py DIR [--json OUT.json]
"""
import json
import statistics
import sys
from pathlib import Path


def pct(obj, key):
    return (obj or {}).get(key) if isinstance(obj, dict) else None


def row(rec, probe):
    s, m, f = rec["slave"], rec["master"], rec["flood"]
    rej = sum((s["link"].get("rejected_by") or {}).values()) if s["link"].get("rejected_by") else s["link"].get("rejected", 0)
    return {
        "tag": rec.get("tag", ""),
        "profile": rec["profile"],
        "rate": rec["rate"],
        "puts": f.get("puts", 0),
        "slave_rejected": rej,
        "age_p50": pct(s["link"]["latency_us"], "p50"),
        "age_p99": pct(s["link"]["latency_us"], "p99"),
        "rtt_p50": pct(m["link"]["latency_us"], "p50"),
        "rtt_p99": pct(m["link"]["latency_us"], "p99"),
        "slave_late_p99": pct(s["loop"]["lateness_us"], "p99"),
        "slave_late_max": pct(s["loop"]["lateness_us"], "max"),
        "master_late_p99": pct(m["loop"]["lateness_us"], "p99"),
        "slave_missed": s["loop"].get("missed_deadlines"),
        "slave_hold": s["hold"]["entries"],
        "track_mean_mm": 1e3 * ((s.get("tracking_error_m") or {}).get("mean") or float("nan")),
        "track_max_mm": 1e3 * ((s.get("tracking_error_m") or {}).get("max") or float("nan")),
        "slave_rss_kib": (s.get("process") or {}).get("peak_rss_kib"),
        "master_rss_kib": (m.get("process") or {}).get("peak_rss_kib"),
        "probe_p99": (probe or {}).get("p99_us"),
        "probe_max": (probe or {}).get("max_us"),
        "slave_rx": s["link"]["rx"],
        "master_tx": m["link"]["tx"],
    }


def fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float) and v != v:
        return "-"
    if isinstance(v, float) and abs(v) < 10:
        return f"{v:.2f}"
    if isinstance(v, float) and v != int(v) and abs(v) < 100:
        return f"{v:.1f}"
    return f"{int(round(v)):,}"


def cell(vals):
    vals = [v for v in vals if v is not None]
    if not vals:
        return "-"
    med = statistics.median(vals)
    return f"{fmt(med)} ({fmt(min(vals))}-{fmt(max(vals))})"


def main():
    if len(sys.argv) < 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if len(sys.argv) >= 2 else 2
    d = Path(sys.argv[1])
    rows = []
    for line in (d / "records.jsonl").read_text().splitlines():
        if not line.strip():
            continue
        rec = json.loads(line)
        p = d / f"probe-{rec.get('tag', '')}.json"
        probe = json.loads(p.read_text())["probe"] if p.exists() else None
        rows.append(row(rec, probe))
    setup = json.loads((d / "setup.json").read_text()) if (d / "setup.json").exists() else {}
    cols = [
        ("puts in 6 s", "puts"),
        ("payloads the slave rejected", "slave_rejected"),
        ("setpoint age p50, us", "age_p50"),
        ("setpoint age p99, us", "age_p99"),
        ("round trip p50, us", "rtt_p50"),
        ("round trip p99, us", "rtt_p99"),
        ("slave loop lateness p99, us", "slave_late_p99"),
        ("slave loop lateness max, us", "slave_late_max"),
        ("master loop lateness p99, us", "master_late_p99"),
        ("slave missed deadlines", "slave_missed"),
        ("tracking error mean, mm", "track_mean_mm"),
        ("tracking error max, mm", "track_max_mm"),
        ("bare loop p99, us", "probe_p99"),
        ("bare loop max, us", "probe_max"),
    ]
    names = {1: "none (baseline)", 0: "full speed"}
    print(f"setup: {json.dumps(setup)}\n")
    print("| profile | flood | " + " | ".join(c[0] for c in cols) + " | slave HOLD entries per run |")
    print("|---|---|" + "---:|" * len(cols) + "---|")
    order = sorted({(r["profile"], r["rate"]) for r in rows},
                   key=lambda k: (k[0] != "secure", {1: 0, 0: 2}.get(k[1], 1), k[1]))
    for prof, rate in order:
        sel = [r for r in rows if r["profile"] == prof and r["rate"] == rate]
        label = names.get(rate, f"{rate:,} puts/s")
        holds = ", ".join(str(r["slave_hold"]) for r in sel)
        print(f"| {prof} | {label} | " + " | ".join(cell([r[k] for r in sel]) for _, k in cols)
              + f" | {holds} |")
    if "--json" in sys.argv:
        out = Path(sys.argv[sys.argv.index("--json") + 1])
        out.write_text(json.dumps({"setup": setup, "runs": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
