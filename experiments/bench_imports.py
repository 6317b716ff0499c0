"""Import time of the modules every jax-using `prs` command loads, per version of a package.

    .venv/bin/python experiments/bench_imports.py --package ml_dtypes --versions 0.7.0 0.6.0 \
        --modules ml_dtypes jax prs_jax.remesh.pipeline --repeats 7 \
        --out experiments/results/bench_import_ml_dtypes.md

Each version is downloaded as a wheel (``pip download --no-deps``, from the package index this
machine uses) and unpacked into a temporary folder put first on ``PYTHONPATH``, so only that
package differs from this virtualenv. Every module is imported in a fresh interpreter
(``python -c "import time; t = time.perf_counter(); import MOD; print(...)"``), ``repeats``
times, interleaved across versions; medians are reported, with the ratio to the first version.
The versions' import of the same module is timed in the same run, so the machine's load affects
them alike.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from prs_jax.results import write_markdown  # noqa: E402

_TIMER = ("import time; t = time.perf_counter(); import {mod}; d = time.perf_counter() - t; "
          "import {pkg}; print(d, {pkg}.__version__)")


def unpack(package: str, version: str, folder: Path) -> Path:
    """Download ``package==version`` (no dependencies) and unpack the wheel under ``folder``."""
    wheels = folder / f"wheels-{version}"
    subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:",
                    "-d", str(wheels), f"{package}=={version}"], check=True)
    site = folder / f"site-{version}"
    for whl in wheels.glob("*.whl"):
        with zipfile.ZipFile(whl) as z:
            z.extractall(site)
    return site


def time_import(module: str, package: str, site: Path) -> tuple[float, str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    out = subprocess.run([sys.executable, "-c", _TIMER.format(mod=module, pkg=package)], env=env,
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), out[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--package", default="ml_dtypes")
    ap.add_argument("--versions", nargs="+", default=["0.7.0", "0.6.0"])
    ap.add_argument("--modules", nargs="+", default=["ml_dtypes", "jax", "prs_jax.remesh.pipeline"])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    times: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        sites = {v: unpack(args.package, v, Path(tmp)) for v in args.versions}
        for r in range(args.repeats):
            for mod in args.modules:
                for v in args.versions:
                    seconds, got = time_import(mod, args.package, sites[v])
                    if got != v:
                        raise SystemExit(f"{args.package} {v} was not the one imported (got {got})")
                    times.setdefault((mod, v), []).append(seconds)
                    print(f"run {r + 1}: import {mod} with {args.package} {v}: {seconds:.3f} s", flush=True)
    header = ["module"] + [f"{args.package} {v} (s)" for v in args.versions] + \
        [f"ratio {v} / {args.versions[0]}" for v in args.versions[1:]]
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for mod in args.modules:
        med = [statistics.median(times[(mod, v)]) for v in args.versions]
        cells = [f"`{mod}`"] + [f"{m:.3f}" for m in med] + [f"{m / med[0]:.2f}" for m in med[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    note = (f"Medians of {args.repeats} fresh interpreters per module and version, interleaved; "
            f"each version of {args.package} unpacked from its wheel and put first on PYTHONPATH "
            "(everything else from this virtualenv); this machine. A module's time includes the "
            "imports it triggers, so `jax` includes `ml_dtypes`.")
    write_markdown(args.out, f"Import time by {args.package} version", note, "\n".join(lines), argv=argv,
                   prog="experiments/bench_imports.py")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
