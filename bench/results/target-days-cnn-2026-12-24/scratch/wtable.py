import json, statistics as st
from pathlib import Path
run = Path("/work/bench-runs/target-days-cnn")
def track(level, seed, day):
    row = "lspe" if day == "same" else "lspe_changed"
    return 100 * json.loads((run / level / f"seed-{seed}" / row / "evaluate" / "metrics.json").read_text())["summary"]["success_rate"]
w = {}
for day in ("same", "changed"):
    for line in open(f"/work/diag/s18/cnn-w240-{day}.jsonl"):
        r = json.loads(line); w[(r["level"], r["seed"], day)] = (100 * r["deployed_success"], 100 * r["steps_off_share"])
print("| level, day | track, seeds 0–4 | window 240 | paired (standard error) | window 240: steps > 1 m off |")
print("|---|---|---|---|---|")
alld = []
for level in ("medium", "hard"):
    for day in ("same", "changed"):
        seeds = [s for s in range(5) if (level, s, day) in w]
        t = [track(level, s, day) for s in seeds]; x = [w[(level, s, day)][0] for s in seeds]
        d = [b - a for a, b in zip(t, x)]; alld += d
        off = st.mean(w[(level, s, day)][1] for s in seeds)
        print(f"| {level}, {day} | {st.mean(t):.1f} ({', '.join('%d' % v for v in t)}) | {st.mean(x):.1f} ({', '.join('%d' % v for v in x)}) | {st.mean(d):+.1f} ({st.stdev(d) / len(d) ** .5:.1f}) | {off:.0f} % |")
print(f"\nall {len(alld)}: {st.mean(alld):+.2f} (se {st.stdev(alld) / len(alld) ** .5:.2f})")
