"""Write generated shapes of chosen families as mesh files, for `prs bench --gt FILE...`.

    .venv/bin/python experiments/export_shapes.py --split val --families shell rounded knurl faceted blade \
        --per-family 2 --out /work/runs/valx

`prs bench --gt val:A-B` draws from the original 13 families only (so old tables keep their
shapes); this writes shapes of any family (e.g. the five newer ones) to files the bench reads.
Shape ``i`` of a family uses the split's seed ``split_seed(split, 1000 + i)``; the bench then
finds their sharp edges by dihedral angle, as for the real meshes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from prs_jax.mesh.io import save_mesh
from prs_jax.shapes import ALL_FAMILIES, generate_shape
from prs_jax.shapes.procedural import split_seed


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="val", choices=["val", "test"])
    ap.add_argument("--families", nargs="+", default=["shell", "rounded", "knurl", "faceted", "blade"],
                    choices=list(ALL_FAMILIES))
    ap.add_argument("--per-family", type=int, default=2)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for fam in args.families:
        for i in range(args.per_family):
            shape = generate_shape(split_seed(args.split, 1000 + i), family=fam)
            path = out / f"{fam}{i}.obj"
            save_mesh(path, shape.verts, shape.faces)
            print(f"{path}: {len(shape.faces)} faces", flush=True)


if __name__ == "__main__":
    main()
