#!/usr/bin/env python3
"""The table of a link-cost run (scripts/link-cost.sh): per variant, the bare ping-pong's round
trip p50 and p99 (median over the rounds, range in brackets), the difference to plain TCP from
the same rounds, the replies that never came, pong's CPU and peak resident memory.

    python3 scripts/link-cost-summary.py DIR [--json OUT.json] [--warmup-s 2]
"""
import json
import statistics
import sys
from pathlib import Path

ORDER = ["tcp", "tls", "quic", "quic-noacl", "quic-1rt", "tcp-1rt"]


def percentile(sorted_vals, q):
    if not sorted_vals:
        return float("nan")
    i = min(len(sorted_vals) - 1, max(0, round(q * (len(sorted_vals) - 1))))
    return sorted_vals[i]


def read_ping(path, warmup):
    """(round trips in us after the warm-up, replies missing after the warm-up: setpoints
    sent, as far as the file's highest sequence number, that no reply matched)."""
    rtts, top = [], warmup
    for line in path.read_text().splitlines():
        cols = [c.strip() for c in line.split(",")]
        try:
            seq = int(cols[0])
        except (ValueError, IndexError):
            continue  # header or comment
        top = max(top, seq)
        if seq <= warmup:
            continue
        if len(cols) > 1 and cols[1]:
            rtts.append(int(cols[1]) / 1e3)
    return sorted(rtts), max(0, top - warmup - len(rtts))


def read_num(path):
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    if not text:
        return None
    if ":" in text:  # ps times= can be [[dd-]hh:]mm:ss
        s = 0
        for part in text.split(":"):
            s = s * 60 + float(part)
        return s
    return float(text)


def med_range(vals):
    vals = [v for v in vals if v is not None and v == v]
    if not vals:
        return "-"
    m = statistics.median(vals)
    lo, hi = min(vals), max(vals)
    f = (lambda v: f"{v:.0f}") if max(abs(lo), abs(hi)) >= 10 else (lambda v: f"{v:.1f}")
    return f"{f(m)} ({f(lo)}-{f(hi)})" if len(vals) > 1 else f(m)


def main():
    args = sys.argv[1:]
    if not args or args[0] in ("-h", "--help"):
        print(__doc__.strip())
        return 0 if args else 2
    d = Path(args[0])
    out_json = args[args.index("--json") + 1] if "--json" in args else None
    warmup_s = float(args[args.index("--warmup-s") + 1]) if "--warmup-s" in args else 2.0
    setup = json.loads((d / "setup.json").read_text())
    warmup = int(warmup_s * 1000)
    runs = {}
    for csv in sorted(d.glob("ping-r*.csv")):
        tag = csv.stem[len("ping-"):]
        rnd, variant = tag.split("-", 1)
        rtts, missing = read_ping(csv, warmup)
        cpu = read_num(d / f"pong-{tag}.cpu_s")
        hwm = read_num(d / f"pong-{tag}.hwm_kb")
        runs.setdefault(variant, {})[rnd] = {
            "p50_us": percentile(rtts, 0.5),
            "p99_us": percentile(rtts, 0.99),
            "samples": len(rtts),
            "missing": missing,
            "pong_cpu_pct": None if cpu is None else 100.0 * cpu / (setup["duration_s"] + 2.5),
            "pong_hwm_mib": None if hwm is None else hwm / 1024.0,
        }
    tcp = runs.get("tcp", {})
    print(f"Link cost, commit {setup['commit']}, {setup['rounds']} round(s) of "
          f"{setup['duration_s']} s per variant (after {warmup_s:g} s of warm-up), "
          f"started {setup['started']}, load before {setup['load_before']}, {setup['cpus']} CPUs.\n")
    print("| variant | RTT p50, us | RTT p99, us | p50 - tcp p50 (same round), us | replies missing | pong CPU, % of one core | pong peak RSS, MiB |")
    print("|---|---|---|---|---|---|---|")
    summary = {"setup": setup, "variants": {}}
    for v in [v for v in ORDER if v in runs] + sorted(set(runs) - set(ORDER)):
        r = runs[v]
        delta = [r[k]["p50_us"] - tcp[k]["p50_us"] for k in r if k in tcp]
        row = {
            "p50_us": [x["p50_us"] for x in r.values()],
            "p99_us": [x["p99_us"] for x in r.values()],
            "delta_p50_us": delta,
            "missing": [x["missing"] for x in r.values()],
            "samples": [x["samples"] for x in r.values()],
            "pong_cpu_pct": [x["pong_cpu_pct"] for x in r.values()],
            "pong_hwm_mib": [x["pong_hwm_mib"] for x in r.values()],
        }
        summary["variants"][v] = row
        miss = ", ".join(f"{m} of {m + s}" for m, s in zip(row["missing"], row["samples"]))
        print(f"| {v} | {med_range(row['p50_us'])} | {med_range(row['p99_us'])} | "
              f"{med_range(delta) if v != 'tcp' else '-'} | {miss} | "
              f"{med_range(row['pong_cpu_pct'])} | {med_range(row['pong_hwm_mib'])} |")
    if out_json:
        Path(out_json).write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
