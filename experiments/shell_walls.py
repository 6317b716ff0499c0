"""The fused band on thin shells, per shape, against the wall thickness in voxels.

    .venv/bin/python experiments/shell_walls.py --shapes 14 --resolutions 64 96 \
        --priors default /work/runs/cand_thin --names v5 thin-ft \
        [--split train --first 9500000 | --split val --indices 4 7 9] [--out experiments/results/shell_walls.md]

Shape ``i`` is ``generate_shape(split_seed(split, i), family="shell")`` for ``i`` in
``first .. first + shapes - 1`` or ``--indices`` (the defaults:
train-split indices of dataset seed 9 from 500,000, which no prior trained on and no calibration
used), rotated with its seed as ``prs bench`` and the validation folders do. The wall thickness
is the generator's own draw (``_family_shell``'s first random number, over the solid's longest
side, which ``generate_shape`` scales to 1), divided by λ. Per shape and prior: the fused band's
FPR where its recall is 0.95 and at the card's threshold (what ``prs remesh`` decides).
Diagnostic: nothing is fitted here.
"""
from __future__ import annotations

import argparse

import numpy as np

from prs_jax.coarse import make_coarse
from prs_jax.fields import distance_direction_to_feature, feature_segments
from prs_jax.priors import load_priors_dir
from prs_jax.priors.inference import predict_fields
from prs_jax.priors.weights import card_band_threshold
from prs_jax.results import write_markdown
from prs_jax.shapes import ALL_FAMILIES, generate_shape, procedural, split_seed
from prs_jax.train.evaluate import band_measures

BAND = 2.0


def wall_fraction(shape) -> float:
    """The shell's wall thickness over its longest side: the first draw of the generator's attempt
    that made ``shape`` (``generate_shape`` retries with a new rng when an attempt's solid is
    invalid; the attempt is the first whose solid has the shape's proportions)."""
    fam = ALL_FAMILIES.index("shell")
    target = np.ptp(shape.verts, axis=0)
    for attempt in range(procedural.MAX_ATTEMPTS):
        wall = np.random.default_rng([shape.seed, fam, attempt]).uniform(0.012, 0.05)
        try:
            solid = procedural._family_shell(np.random.default_rng([shape.seed, fam, attempt]))
        except (ValueError, RuntimeError):
            continue
        box = np.asarray(solid.bounding_box())
        extent = box[3:] - box[:3]
        if np.allclose(extent / extent.max(), target, atol=1e-6):
            return float(wall / extent.max())
    raise ValueError(f"no attempt of the shell generator reproduces {shape.name}: its wall is unknown")


def draw(points, names, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for j, name in enumerate(names):
        for res, marker in ((64, "o"), (96, "s"), (128, "^")):
            pts = [(w, f[j]) for r, w, f in points if r == res]
            if pts:
                ax.scatter(*zip(*pts), marker=marker, s=28, alpha=0.75, color=f"C{j}", label=f"{name}, {res} voxels")
    ax.axhline(0.03, color="k", lw=0.8, ls="--", label="target FPR 0.03")
    ax.set_xlabel("wall thickness (λ, voxels)")
    ax.set_ylabel("band FPR at recall 0.95 (full mesh)")
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def rewall(path: str, figure: str | None) -> None:
    """Rewrite the wall column of a table this script wrote (tables written before f061b17 read the
    wall of the generator's first attempt, wrong for shapes made on a later one). λ = the old value
    times the ratio of the walls, since the voxel size does not change."""
    fam = ALL_FAMILIES.index("shell")
    lines, points, walls = open(path).read().splitlines(), [], {}
    for i, line in enumerate(lines):
        cells = [c.strip() for c in line.strip("|").split("|")]
        if not (cells[0].startswith("shell_") and cells[1].isdigit()):
            continue
        shape = generate_shape(int(cells[0].split("_")[1]), family="shell")
        if shape.name not in walls:
            seed = shape.seed
            first = np.random.default_rng([seed, fam, 0]).uniform(0.012, 0.05)
            box = np.asarray(procedural._family_shell(np.random.default_rng([seed, fam, 0])).bounding_box())
            walls[shape.name] = wall_fraction(shape) / (first / (box[3:] - box[:3]).max())
        cells[2] = f"{float(cells[2]) * walls[shape.name]:.2f}"
        lines[i] = "| " + " | ".join(cells) + " |"
        n_priors = (len(cells) - 3) // 2
        points.append((int(cells[1]), float(cells[2]), [float(c) for c in cells[3:3 + n_priors]]))
    head = next(i for i, line in enumerate(lines) if line.startswith("| shape"))
    lines.insert(head, f"Wall column recomputed for the generator's attempt that made each shape by "
                       f"`python experiments/shell_walls.py --rewall {path}` (f061b17); the other "
                       f"columns are the original run's.\n")
    open(path, "w").write("\n".join(lines) + "\n")
    if figure:
        names = [c.strip()[:-len(" FPR at recall 0.95")] for c in lines[head + 1].strip("|").split("|")
                 if c.strip().endswith("FPR at recall 0.95")]
        draw(points, names, figure)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=14)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[64, 96])
    ap.add_argument("--split", default="train")
    ap.add_argument("--first", type=int, default=9_500_000)
    ap.add_argument("--indices", type=int, nargs="+", default=None,
                    help="split indices instead of --first/--shapes (e.g. the val folders' shells: 4 7 9)")
    ap.add_argument("--priors", nargs="+", default=["default"])
    ap.add_argument("--names", nargs="+", default=None)
    ap.add_argument("--out", default="experiments/results/shell_walls.md")
    ap.add_argument("--figure", default=None, help="also draw FPR against wall thickness (PNG)")
    ap.add_argument("--rewall", default=None,
                    help="recompute only the wall column of this existing table (in place; the FPR "
                         "columns do not depend on it) and redraw --figure from it")
    args = ap.parse_args(argv)
    if args.rewall:
        return rewall(args.rewall, args.figure)
    names = args.names or args.priors
    if len(names) != len(args.priors):
        raise SystemExit("--names needs one name per --priors entry")
    priors = [load_priors_dir(p, need_flip=False)[0] for p in args.priors]
    head = ["shape", "resolution", "wall (λ)"] + [f"{n} FPR at recall 0.95" for n in names] + [
        f"{n} recall / FPR at card t" for n in names]
    lines = ["| " + " | ".join(head) + " |", "| --- | ---: | " + " | ".join("---:" for _ in head[2:]) + " |"]
    points = []   # (resolution, wall in λ, FPR at recall 0.95 per prior)
    indices = args.indices or [args.first + i for i in range(args.shapes)]
    for index in indices:
        seed = split_seed(args.split, index)
        shape = generate_shape(seed, family="shell")
        frac = wall_fraction(shape)
        for res in args.resolutions:
            c = make_coarse(shape, seed=seed, resolution=res)
            d = np.asarray(distance_direction_to_feature(
                c.mc_verts, feature_segments(c.gt_verts, c.gt_feature_edges), c.voxel_size)[0], np.float64)
            at95, card = [], []
            for fields in priors:
                p = np.asarray(predict_fields(fields, c.mc_verts, c.mc_faces, c.voxel_size)["band"], np.float64)
                m = band_measures(p, d <= BAND, threshold=card_band_threshold(fields))
                at95.append(f"{m['band_head_fpr_at_target']:.3f}")
                card.append(f"{m['band_head_recall']:.3f} / {m['band_head_fpr']:.3f}")
            points.append((res, frac / c.voxel_size, [float(a) for a in at95]))
            lines.append(f"| {shape.name} | {res} | {frac / c.voxel_size:.2f} | " + " | ".join(at95 + card) + " |")
            print(lines[-1], flush=True)
    if args.figure:
        draw(points, names, args.figure)
    print(write_markdown(args.out, "Fused band on thin shells, by wall thickness",
                         f"Priors {', '.join(f'{n} = `{p}`' for n, p in zip(names, args.priors))}. Shells "
                         f"{args.split}:{','.join(map(str, indices))}; band = true d ≤ 2λ.",
                         "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
