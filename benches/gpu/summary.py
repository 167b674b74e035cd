#!/usr/bin/env python3
"""The end of benches/gpu/run.sh: one summary table of the throughput cells (ours beside
PyTorch in the same precision), the list of failed steps, and every step's output, exit code
and rows in one JSON. Exit 1 if any step failed. Standard library only.

    python3 benches/gpu/summary.py LOG_DIR OUT_JSON VULKAN PYTORCH SECONDS
"""

import json
import pathlib
import re
import sys


def steps_of(log):
    steps = {}
    for txt in sorted(log.glob("*.txt")):
        rc = (log / (txt.stem + ".rc")).read_text().strip()
        steps[txt.stem] = {"exit_code": int(rc), "output": txt.read_text(errors="replace")}
    return steps


def device_of(info):
    """Adapter, driver and kernel family from `mmgcn info`'s output."""
    out = {}
    lines = info.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("cooperative matrices ("):
            configs = []
            for more in lines[i + 1:]:
                if not more.startswith("  "):
                    break
                configs.append(more.strip())
            out["cooperative matrices"] = "; ".join(configs)
            continue
        if line.startswith("chosen: "):
            out["adapter"] = line[len("chosen: "):]
        m = re.match(r"\s*\[\d+\] .* driver (.*)$", line)
        if m and "driver" not in out:
            out["driver"] = m.group(1).strip()
        for key in ("subgroup sizes", "cooperative matrices"):
            if line.startswith(key):
                out[key] = line.split(":", 1)[1].strip() or "(listed below it)"
    return out


def rows_of(log):
    rows = []
    for path in sorted(log.glob("bench_*.json")):
        family = path.stem.split("_")[1]
        doc = json.loads(path.read_text())
        for r in doc["rows"]:
            rows.append({**r, "family": family, "device": doc["device"]})
    return rows


def tuned_of(steps):
    """The rule's against the tuned tiles per model and N, from each tune step's last table."""
    lines = ["| tune step | model | N | rule ms | tuned ms | speedup |", "|---|---|---|---|---|---|"]
    for name, s in sorted(steps.items()):
        if not name.startswith("tune_"):
            continue
        table = s["output"].split("rule ms", 1)
        for line in (table[1].splitlines()[1:] if len(table) == 2 else []):
            cells = line.split()
            if len(cells) == 5 and cells[4].endswith("x"):
                lines.append("| " + " | ".join([name] + cells) + " |")
    return "\n".join(lines) if len(lines) > 2 else None


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


MODELS = {"PGCN": 0, "TFGCN": 1, "MMGCN": 2}


def table(rows):
    order = lambda r: (r["family"], MODELS.get(r["model"], 9), r["n"], r["precision"] != "f32")
    ours = sorted((r for r in rows if r["runner"] == "ours"), key=order)
    torch = {(r["model"], r["n"], r["precision"]): r for r in rows if r["runner"] == "torch"}
    lines = ["| family | model | N | precision | windows/s | ms/window | rel error | "
             "PyTorch windows/s (same precision) | PyTorch rel error | time / PyTorch's (x) | "
             "PyTorch TF32 windows/s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in ours:
        t = torch.get((r["model"], r["n"], r["precision"]), {})
        tf32 = torch.get((r["model"], r["n"], "tf32"), {}) if r["precision"] == "f32" else {}
        ratio = None
        if r.get("median_s") and t.get("median_s"):
            ratio = r["median_s"] / t["median_s"]
        err = "FAILED" if "failed" in r else fmt(r.get("rel"), ".2e")
        terr = "FAILED" if "failed" in t else fmt(t.get("rel"), ".2e")
        lines.append(
            f"| {r['family']} | {r['model']} | {r['n']} | {r['precision']} | "
            f"{fmt(r.get('windows_per_s'), '.2f')} | {fmt(r.get('ms_per_window'), '.3f')} | {err} | "
            f"{fmt(t.get('windows_per_s'), '.2f')} | {terr} | {fmt(ratio, '.2f')} | "
            f"{fmt(tf32.get('windows_per_s'), '.2f')} |")
    return "\n".join(lines)


def main(log, out, vulkan, pytorch, seconds):
    log = pathlib.Path(log)
    steps = steps_of(log)
    device = device_of(steps.get("info", {}).get("output", ""))
    rows = rows_of(log)
    # The bench's own record names the adapter it ran on (info's list may hold others).
    if rows and "adapter" in rows[0]["device"]:
        bench = rows[0]["device"]
        device["adapter"] = f"{bench['adapter']} ({bench.get('backend', '?')})"
        device["driver"] = f"{bench.get('driver', '?')} {bench.get('driver_info', '')}".strip()
    failed = [name for name, s in steps.items() if s["exit_code"] != 0]
    print()
    print(f"adapter: {device.get('adapter', '?')}; driver: {device.get('driver', '?')}")
    print(f"vulkan: {vulkan}")
    print(f"subgroup sizes: {device.get('subgroup sizes', '?')}; cooperative matrices: "
          f"{device.get('cooperative matrices', '?')}")
    print(f"pytorch: {pytorch}; {seconds} s in all")
    print(table(rows))
    print(f"(ms/window: median forward / N; rel error: against the f64 reference on the checked "
          f"windows; time / PyTorch's below 1 is faster)")
    tuned = tuned_of(steps)
    if tuned:
        print(tuned)
        print("(each model's forwards with the rule's tiles and the tuned ones, interleaved on one "
              "context; the throughput table above ran with the tuned ones)")
    print(f"{len(steps)} steps, {len(failed)} failed{': ' + ', '.join(failed) if failed else ''}")
    doc = {"vulkan": vulkan, "pytorch": pytorch, "seconds": int(seconds), "device": device,
           "rows": rows, "tuned": tuned, "failed": failed, "steps": steps}
    pathlib.Path(out).write_text(json.dumps(doc, indent=1))
    print(f"wrote {out}")
    return 1 if failed else 0


if __name__ == "__main__":
    if len(sys.argv) != 6:
        sys.exit(__doc__)
    sys.exit(main(*sys.argv[1:]))
