"""One row per pipeline and target from what `mmgcn kernels --compile` printed on stderr under
RADV_DEBUG=shaderstats (benches/gpu/isa.sh): each `mmgcn-pipeline kernel=... overrides=...`
line the library prints before it creates a pipeline, and the statistics ACO prints while it
compiles it.

    python3 benches/gpu/isa_table.py [--json FILE] TARGET=LOG...

Columns: VGPRs and SGPRs allocated, the SGPRs the program needs before scheduling ("SGPR
demand", ACO's Pre-Sched SGPRs), VGPR / SGPR spills, scratch bytes per lane, LDS bytes, code
bytes, instructions, occupancy as waves of 64 per SIMD (ACO's "Subgroups per SIMD" counts
RADV's compute waves: wave32 on RDNA, so halved there; wave64 on GCN, out of 10), and ACO's
static latency and inverse-throughput estimates (cycles; an estimate from the schedule, not a
timing). Exit 1 when a pipeline outside the blocked family (the tiled and coop families and the
shared kernels, the ones a GPU runs) spills or uses scratch on any target, when a pipeline has
no statistics, or when a coop pipeline whose disassembly is in the log (RADV_DEBUG=asm) holds no
matrix instruction (`v_wmma_*`, counted in the column "wmma"); the blocked family's (shaped for
CPU adapters) are reported only.
"""

from __future__ import annotations

import argparse
import json
import re
import sys

GCN = {"vega10", "vega12", "vega20", "polaris10", "polaris11", "polaris12", "raven", "raven2",
       "renoir", "tonga", "fiji", "carrizo", "stoney", "hawaii", "bonaire", "kabini", "arcturus",
       "aldebaran"}
FIELDS = {
    "VGPRs": "vgprs",
    "SGPRs": "sgprs",
    "Pre-Sched SGPRs": "sgpr_demand",
    "Pre-Sched VGPRs": "vgpr_demand",
    "Spilled VGPRs": "vgpr_spills",
    "Spilled SGPRs": "sgpr_spills",
    "Scratch size": "scratch",
    "LDS size": "lds",
    "Code size": "code",
    "Instructions": "instructions",
    "Subgroups per SIMD": "waves",
    "Latency": "latency",
    "Inverse Throughput": "inverse_throughput",
}
LABEL = re.compile(r"^mmgcn-pipeline kernel=(\S+) entry=(\S+) precision=(\S+) overrides=(\S+)$")


def parse(target: str, text: str) -> tuple[list[dict], list[str]]:
    """The rows of one target's log, and the pipelines left without statistics."""
    rows, missing, current, stats = [], [], None, None
    for line in text.splitlines():
        m = LABEL.match(line.strip())
        if m:
            if current is not None and stats is None:
                missing.append(current["kernel"])
            current = dict(target=target, kernel=m[1], entry=m[2], precision=m[3], overrides=m[4])
            stats = None
            continue
        # The disassembly (RADV_DEBUG=asm) comes between a label and its statistics.
        if current is not None and stats is None:
            if line.startswith("disasm:"):
                current["asm"] = True
            elif "v_wmma" in line:
                current["wmma"] = current.get("wmma", 0) + 1
        if "*** SHADER STATS ***" in line:
            stats = {}
            continue
        if stats is not None and current is not None and ":" in line:
            key, _, value = line.partition(":")
            name = FIELDS.get(key.strip())
            if name and value.strip().lstrip("-").isdigit():
                stats[name] = int(value)
        if line.startswith("****") and stats is not None and current is not None:
            rdna = target not in GCN
            stats["waves64"] = stats.get("waves", 0) / 2 if rdna else stats.get("waves", 0)
            rows.append({**current, **stats})
            current = None
    if current is not None and stats is None:
        missing.append(current["kernel"])
    # One row per pipeline: the same kernel, precision and overrides in two contexts is one.
    seen, unique = set(), []
    for r in rows:
        key = (r["kernel"], r["entry"], r["precision"], r["overrides"])
        if key not in seen:
            seen.add(key)
            unique.append(r)
    return unique, missing


def gated(row: dict) -> bool:
    return not row["kernel"].startswith("blocked/")


def lacks_matrix_instructions(row: dict) -> bool:
    """A real coop pipeline whose disassembly was logged and holds no v_wmma."""
    coop = row["kernel"].startswith("coop/") and not row["kernel"].endswith("_emulated")
    return coop and row.get("asm", False) and not row.get("wmma", 0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="+", help="TARGET=LOG")
    p.add_argument("--json", help="write the rows here too")
    args = p.parse_args(argv)
    all_rows, problems = [], []
    for spec in args.logs:
        target, _, path = spec.partition("=")
        rows, missing = parse(target, open(path, encoding="utf-8", errors="replace").read())
        if not rows:
            problems.append(f"{target}: no pipeline statistics in {path}")
        problems += [f"{target}: {k}: no statistics after its label" for k in missing]
        all_rows += rows
    head = ("target", "kernel", "overrides", "prec", "VGPR", "SGPR", "SGPRdem", "VGPRsp", "SGPRsp",
            "scratch", "LDS", "code", "instr", "waves64", "latency", "invthru", "wmma")
    print(" ".join(f"{h:>8}" if i > 2 else h for i, h in enumerate(head)))
    for r in all_rows:
        cells = [r["target"], r["kernel"], r["overrides"], r["precision"]] + [
            str(r.get(k, "?")) for k in ("vgprs", "sgprs", "sgpr_demand", "vgpr_spills", "sgpr_spills",
                                          "scratch", "lds", "code", "instructions")
        ] + [f"{r.get('waves64', 0):g}", str(r.get("latency", "?")), str(r.get("inverse_throughput", "?")),
             str(r.get("wmma", 0)) if r.get("asm") else "-"]
        print(f"{cells[0]:<8} {cells[1]:<34} {cells[2]:<40} {cells[3]:<4} " + " ".join(f"{c:>8}" for c in cells[4:]))
        if gated(r) and (r.get("vgpr_spills", 0) or r.get("sgpr_spills", 0) or r.get("scratch", 0)):
            problems.append(f"{r['target']}: {r['kernel']} {r['overrides']} {r['precision']}: "
                            f"spills {r.get('vgpr_spills', 0)} VGPRs, {r.get('sgpr_spills', 0)} SGPRs, "
                            f"scratch {r.get('scratch', 0)} bytes")
        if lacks_matrix_instructions(r):
            problems.append(f"{r['target']}: {r['kernel']} {r['overrides']} {r['precision']}: "
                            "no v_wmma instruction in its disassembly")
    targets = sorted({r["target"] for r in all_rows})
    print(f"{len(all_rows)} pipeline rows over {len(targets)} targets ({', '.join(targets)})")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"rows": all_rows, "problems": problems}, f, indent=1)
    for pr in problems:
        print(f"isa: {pr}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
