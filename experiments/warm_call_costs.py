"""What a warm `prs remesh` call still spends on JAX's tracing, lowering and compilation.

    .venv/bin/python experiments/warm_call_costs.py --faces 100000 --repeats 3 \
        --out experiments/results/warm_call_costs.md

A new process with a warm cache (the persistent compilation cache and the exported stage programs
under ``PRS_JAX_CACHE_DIR``, filled by one cold call first) should load its executables without
tracing any stage again. This measures what it still does. The warm calls run the real CLI in a
subprocess, with listeners on ``jax.monitoring``'s events:

- the jaxpr traces, per traced function;
- the lowerings to MLIR;
- the backend compiles (cache misses);
- the compilation cache's retrievals, hits and misses.

The table gives the medians over ``--repeats`` warm calls. Each wall time is the whole
process's, start-up included. The backend compile row includes the compilation cache's
lookups and loads (``compile_or_get_cached``), so the rows above it add up to JAX's share.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from perf_common import REPO, make_input, run_cli  # the perf scripts' shared helpers

# runs `prs` with listeners on jax.monitoring; at exit, the per-event sums go to $PRS_MONITOR_OUT
_RUNNER = r"""
import atexit, collections, json, os, sys
import jax.monitoring as mon
durations = collections.defaultdict(lambda: [0, 0.0])
counts = collections.Counter()
def on_duration(event, secs, **kw):
    d = durations[(event, kw.get("fun_name", ""))]
    d[0] += 1
    d[1] += secs
def on_event(event, **kw):
    counts[event] += 1
mon.register_event_duration_secs_listener(on_duration)
mon.register_event_listener(on_event)
def dump():
    with open(os.environ["PRS_MONITOR_OUT"], "w") as fh:
        json.dump(dict(durations=[[e, f, n, s] for (e, f), (n, s) in durations.items()],
                       counts=dict(counts)), fh)
atexit.register(dump)
from prs_jax.cli import main
sys.argv[0] = "prs"
sys.exit(main())
"""

EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "tracing",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lowering",
    "/jax/core/compile/backend_compile_duration": "backend compile (cache lookups and loads included)",
    "/jax/compilation_cache/cache_retrieval_time_sec": "of which: loading cached executables",
}


def warm_call(root: Path, args: list[str], cache: Path, cwd: Path) -> tuple[float, dict]:
    out = cwd / "monitor.json"
    env = dict(os.environ, PYTHONPATH=str(root), PRS_JAX_CACHE_DIR=str(cache), PRS_MONITOR_OUT=str(out))
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _RUNNER, *args], env=env, cwd=cwd,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t
    if proc.returncode:
        raise SystemExit(f"prs {' '.join(args)} failed:\n{proc.stderr[-2000:]}")
    return wall, json.loads(out.read_text())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=100_000)
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="experiments/results/warm_call_costs.md")
    args = ap.parse_args(argv)
    from prs_jax.results import write_markdown

    work = Path(tempfile.mkdtemp(prefix="prs_warm_costs_"))
    try:
        path, n_faces, res = make_input(work, args.faces, args.shape)
        cache = work / "cache"
        cmd = ["remesh", str(path), "-o", str(work / "out.obj"), "-q"]
        cold, _, code = run_cli(REPO, cmd, cache, work)
        if code:
            raise SystemExit("the cold call failed")
        print(f"cold call: {cold:.1f} s", flush=True)
        walls, per_event, per_fun, counts = [], collections.defaultdict(list), collections.defaultdict(list), \
            collections.defaultdict(list)
        for rep in range(args.repeats):
            wall, mon = warm_call(REPO, cmd, cache, work)
            walls.append(wall)
            sums, funs = collections.Counter(), collections.Counter()
            for event, fun, n, secs in mon["durations"]:
                if event in EVENTS:
                    sums[event] += secs
                    if event == "/jax/core/compile/jaxpr_trace_duration":
                        funs[fun] += secs
            for event in EVENTS:
                per_event[event].append(sums[event])
            for fun, secs in funs.items():
                per_fun[fun].append(secs)
            for key in ("/jax/compilation_cache/cache_hits", "/jax/compilation_cache/cache_misses"):
                counts[key].append(mon["counts"].get(key, 0))
            n_traces = sum(n for e, _, n, _ in mon["durations"] if e == "/jax/core/compile/jaxpr_trace_duration")
            counts["traces"].append(n_traces)
            print(f"warm call {rep + 1}: {wall:.1f} s; " + ", ".join(
                f"{EVENTS[e]} {sums[e]:.2f} s" for e in EVENTS) + f"; {n_traces} traces", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    def med(xs) -> float:
        return float(np.median(xs)) if xs else 0.0

    lines = ["| what | seconds (median) | share of the warm call |", "| --- | ---: | ---: |",
             f"| warm call, whole process | {med(walls):.2f} | 100% |"]
    for event, name in EVENTS.items():
        lines.append(f"| {name} | {med(per_event[event]):.2f} | {100 * med(per_event[event]) / med(walls):.0f}% |")
    jax_share = sum(med(per_event[e]) for e in list(EVENTS)[:3])
    lines.append(f"| JAX in all (tracing, lowering, compiles) | {jax_share:.2f} | "
                 f"{100 * jax_share / med(walls):.0f}% |")
    lines.append(f"\nCold call (empty cache, the run that fills it): {cold:.1f} s. Per warm call: "
                 f"{med(counts['traces']):.0f} traces, {med(counts['/jax/compilation_cache/cache_hits']):.0f} "
                 f"compilation-cache hits, {med(counts['/jax/compilation_cache/cache_misses']):.0f} misses.")
    top = sorted(per_fun.items(), key=lambda kv: -med(kv[1]))[:12]
    lines += ["", "The functions a warm call traces, longest first:", "",
              "| traced function | seconds (median) |", "| --- | ---: |"]
    lines += [f"| `{fun}` | {med(secs):.3f} |" for fun, secs in top]
    print(write_markdown(args.out, "What a warm `prs remesh` call spends on JAX",
                         f"MC33 mesh of test:{args.shape} with {n_faces} faces ({res} voxels); shipped priors; "
                         f"this machine (2 CPU cores); {args.repeats} warm calls, each a new process with the "
                         "cache the cold call filled; times from jax.monitoring's events.",
                         "\n".join(lines), argv=argv, prog="experiments/warm_call_costs.py"))


if __name__ == "__main__":
    main()
