"""What a warm `prs remesh` call spends on JAX itself: tracing, lowering and loading compiled
programs from the persistent cache, per jitted function, from JAX's own compile log.

    .venv/bin/python experiments/cli_overhead.py --faces 100000 --out experiments/results/cli_overhead.md

An MC33 mesh of test shape 0 with about ``--faces`` faces is remeshed from the command line
twice with a fresh compilation cache: the first call fills the cache, the second (the one every
later call resembles) runs with ``JAX_LOG_COMPILES=1``. Its log lines "Finished tracing ...",
"Finished jaxpr to MLIR module conversion ..." and "Finished XLA compilation of ..." (a cache
load when the cache hits) are summed per function. Wall times of both calls are reported; the
module import time is that of ``python -X importtime`` for the modules the command loads.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from perf_common import make_input  # the perf scripts' shared helpers

REPO = Path(__file__).resolve().parents[1]

from prs_jax.results import write_markdown  # noqa: E402

_LINE = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation of) "
                   r"(?:jit\()?([^ )]+)\)? (?:for jit )?in ([0-9.e-]+) sec")
_KIND = {"tracing": "trace", "jaxpr to MLIR module conversion": "lower", "XLA compilation of": "compile/load"}


def summarise(log: str):
    """``(totals {kind: s}, per function {name: {kind: s}}, calls {name: n traced})``."""
    per = collections.defaultdict(lambda: collections.Counter())
    calls = collections.Counter()
    for line in log.splitlines():
        m = _LINE.search(line)
        if m:
            kind = _KIND[m.group(1)]
            per[m.group(2)][kind] += float(m.group(3))
            calls[m.group(2)] += kind == "trace"
    totals = collections.Counter()
    for c in per.values():
        totals.update(c)
    return totals, per, calls


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=100000)
    ap.add_argument("--top", type=int, default=12)
    ap.add_argument("--out", default="experiments/results/cli_overhead.md")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        mesh, faces, res = make_input(tmp, args.faces, 0)
        env = dict(os.environ, PRS_JAX_CACHE_DIR=str(tmp / "cache"))
        cmd = [sys.executable, "-c", "import sys; from prs_jax.cli import main; sys.argv[0] = 'prs'; sys.exit(main())",
               "remesh", str(mesh), "-o", str(tmp / "out.obj"), "-q"]
        walls = []
        for extra in ({}, {"JAX_LOG_COMPILES": "1"}):
            t = time.perf_counter()
            proc = subprocess.run(cmd, env=dict(env, **extra), cwd=REPO, capture_output=True, text=True)
            walls.append(time.perf_counter() - t)
            if proc.returncode != 0:
                raise SystemExit(f"cli_overhead: prs remesh failed: {proc.stderr.strip().splitlines()[-1]}")
        totals, per, calls = summarise(proc.stderr)
        imp = subprocess.run([sys.executable, "-X", "importtime", "-c",
                              "import prs_jax.cli.main, prs_jax.remesh.pipeline, prs_jax.priors.providers"],
                             cwd=REPO, capture_output=True, text=True).stderr
        import_s = max((int(x.split("|")[1]) for x in imp.splitlines() if x.startswith("import time:")
                        and x.split("|")[1].strip().isdigit()), default=0) / 1e6
    jax_s = sum(totals.values())
    ranked = sorted(per.items(), key=lambda kv: -sum(kv[1].values()))[: args.top]
    rows = [f"| {name} | {calls[name]} | {c['trace']:.2f} | {c['lower']:.2f} | {c['compile/load']:.2f} | "
            f"{sum(c.values()):.2f} |" for name, c in ranked]
    desc = (f"MC33 mesh of test shape 0: {faces} faces ({res} voxels). First call (fills the cache): "
            f"{walls[0]:.1f} s; warm call: {walls[1]:.1f} s wall, of which JAX's own work is {jax_s:.1f} s: "
            f"tracing {totals['trace']:.1f} s, "
            f"lowering to MLIR {totals['lower']:.1f} s, compiling or loading from the cache "
            f"{totals['compile/load']:.1f} s. Importing the modules the command needs: {import_s:.1f} s "
            "(`python -X importtime`, largest cumulative).")
    body = "\n".join(["| function (warm call) | traced | trace (s) | lower (s) | compile/load (s) | total (s) |",
                      "| --- | --- | --- | --- | --- | --- |", *rows])
    write_markdown(args.out, "JAX overhead of a warm `prs remesh` call", desc, body, argv=argv)
    print(desc + "\n\n" + body)


if __name__ == "__main__":
    main()
