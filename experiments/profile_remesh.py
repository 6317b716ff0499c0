"""Where `prs remesh` spends its time: per function, compile vs run, host vs device.

    .venv/bin/python experiments/profile_remesh.py --faces 50000 200000 --out experiments/results/profile_remesh.md

MC33 meshes of one generated test shape at resolutions chosen to give about the requested face
counts are remeshed with the shipped priors, twice in one process: the first (cold) call
includes JAX compilation, the second (warm) does not. Every wrapped function blocks on its
result (``jax.block_until_ready``) before its clock stops, so asynchronous device work is
charged to the function that launched it, not to whichever later call waited for it. The
wrapping costs a little overlap between host and device work; totals are within a few percent
of an unwrapped run (both are printed).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import functools
import importlib
import time

import jax

from prs_jax.coarse import coarse_with_faces
from prs_jax.priors import load_priors_dir
from prs_jax.priors.providers import LearnedProvider
from prs_jax.remesh.collapse import CollapseConfig
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.results import write_markdown
from prs_jax.shapes import generate_shape, split_seed

# (module, attribute, label, device: True when the work is mostly jitted XLA)
TARGETS = [
    ("prs_jax.remesh.pipeline", "prepare", "prepare (validate, λ, invariants)", False),
    ("prs_jax.priors.inference", "dense_patches", "priors: patch covering (host)", False),
    ("prs_jax.priors.inference", "patch_inputs", "priors: patch inputs (host)", False),
    ("prs_jax.priors.inference", "run_model", "priors: model {task}", True),
    ("prs_jax.priors.providers", "refine_snap_targets", "refinement of snap targets (host)", False),
    ("prs_jax.remesh.pipeline", "collapse_edges", "collapse (host)", False),
    ("prs_jax.remesh.pipeline", "replay_collapse", "collapse replayed around harm (host)", False),
    ("prs_jax.remesh.pipeline", "snap_vertices", "snap (jitted)", True),
    ("prs_jax.remesh.flip", "flip_iterations", "flip iterations (jitted)", True),
    ("prs_jax.remesh.pipeline", "aligned_scores", "flip: scores aligned to edges (host)", False),
    ("prs_jax.remesh.pipeline", "postprocess", "postprocess (jitted)", True),
    ("prs_jax.remesh.guard", "_deviation", "guard: measure harm (igl)", False),
    ("prs_jax.remesh.guard", "harm_region", "guard: harm region (host)", False),
    ("prs_jax.remesh.pipeline", "invariant_summary", "invariants check of the output (host)", False),
]


@contextlib.contextmanager
def instrumented(times: dict):
    """Wrap every target so it blocks on its result and adds its seconds to ``times``."""
    saved = []

    def wrap(fn, label):
        @functools.wraps(fn)
        def inner(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            jax.block_until_ready(out)
            # run_model's label names the prior's task (fields "joint", "flip")
            name = label.format(task=a[0][2].task) if "{task}" in label else label
            times[name] += time.perf_counter() - t
            return out
        return inner

    for mod_name, attr, label, _ in TARGETS:
        mod = importlib.import_module(mod_name)
        if not hasattr(mod, attr):
            continue
        saved.append((mod, attr, getattr(mod, attr)))
        setattr(mod, attr, wrap(getattr(mod, attr), label))
    try:
        yield
    finally:
        for mod, attr, fn in saved:
            setattr(mod, attr, fn)


def profile_once(c, provider, *, wrap: bool, collapse=None):
    times = collections.defaultdict(float)
    quiet = lambda *a, **k: None  # noqa: E731
    ctx = instrumented(times) if wrap else contextlib.nullcontext()
    with ctx:
        t = time.perf_counter()
        out = remesh(c.mc_verts, c.mc_faces, provider, RemeshConfig(voxel_size=c.voxel_size, collapse=collapse),
                     log=quiet)
        total = time.perf_counter() - t
    return total, dict(times), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, nargs="+", default=[50_000, 200_000])
    ap.add_argument("--shape", type=int, default=0)
    ap.add_argument("--collapse", default="0.33",
                    help="the feature-aware collapse to this face fraction, or 'none' (default 0.33, the pipeline's)")
    ap.add_argument("--out", default="experiments/results/profile_remesh.md")
    args = ap.parse_args(argv)
    collapse = None if args.collapse == "none" else CollapseConfig(face_fraction=float(args.collapse))
    fields, flip = load_priors_dir("default")
    shape = generate_shape(split_seed("test", args.shape))
    labels, device = [], {}
    for _, _, label, dev in TARGETS:
        for lab in ([label.format(task=p[2].task) for p in (*fields, flip)] if "{task}" in label else [label]):
            labels.append(lab)
            device[lab] = dev
    columns = {}
    for target in args.faces:
        c, res = coarse_with_faces(shape, target)
        prov = LearnedProvider(fields, flip)
        cold_total, cold, _ = profile_once(c, prov, wrap=True, collapse=collapse)
        warm_total, warm, out = profile_once(c, prov, wrap=True, collapse=collapse)
        plain_total, _, _ = profile_once(c, prov, wrap=False, collapse=collapse)
        n = len(c.mc_faces)
        columns[n] = dict(res=res, cold=cold, warm=warm, cold_total=cold_total,
                          warm_total=warm_total, plain_total=plain_total,
                          guard_rounds=out["report"].get("guard", {}).get("rounds", 0))
        print(f"{n} faces (res {res}): cold {cold_total:.1f} s, warm {warm_total:.1f} s, "
              f"warm unwrapped {plain_total:.1f} s")
        for lab in labels:
            print(f"  {lab:<42} cold {cold.get(lab, 0):7.2f}  warm {warm.get(lab, 0):7.2f}")
    sizes = list(columns)
    header = "| function | where | " + " | ".join(f"{n} faces: cold / warm (s)" for n in sizes) + " |"
    lines = [header, "| --- | --- | " + " | ".join("---" for _ in sizes) + " |"]
    for lab in labels:
        cells = [f"{columns[n]['cold'].get(lab, 0):.2f} / {columns[n]['warm'].get(lab, 0):.2f}" for n in sizes]
        lines.append(f"| {lab} | {'device (XLA)' if device[lab] else 'host'} | " + " | ".join(cells) + " |")
    lines.append("| **total (wrapped)** | | " + " | ".join(
        f"{columns[n]['cold_total']:.1f} / {columns[n]['warm_total']:.1f}" for n in sizes) + " |")
    lines.append("| total unwrapped, warm | | " + " | ".join(
        f"{columns[n]['plain_total']:.1f}" for n in sizes) + " |")
    lines.append("| unaccounted, warm (Python glue, fusion, to_numpy) | | " + " | ".join(
        f"{columns[n]['warm_total'] - sum(columns[n]['warm'].values()):.1f}" for n in sizes) + " |")
    lines.append("| resolution / guard re-runs | | " + " | ".join(
        f"{columns[n]['res']} / {columns[n]['guard_rounds']}" for n in sizes) + " |")
    body = ("In-process, one Python process per table; cold = first call (compilation included), "
            "warm = second call on the same mesh. Each function blocks on its result before its "
            "clock stops. The guard's re-runs call the jitted stages again, so their times are "
            "summed in.\n\n" + "\n".join(lines))
    write_markdown(args.out, "Profile of `prs remesh` by function",
                   f"Shape test:{args.shape}; shipped priors; this machine (2 CPU cores).", body,
                   prog="experiments/profile_remesh.py")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
