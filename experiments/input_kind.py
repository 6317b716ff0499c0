"""Which inputs look like marching-cubes output: the statistics behind `prs remesh`'s input check.

    .venv/bin/python experiments/input_kind.py --shapes 8

For validation-split generated shapes (never the real evaluation meshes) it measures the two
statistics of :func:`prs_jax.mesh.host.input_profile` on
  - MC33 meshes at 48, 96 and 192 voxels (randomly rotated), clean and with 0.1λ vertex jitter;
  - the CAD tessellation itself (what fandisk is);
  - MC33 of the shape unrotated (axis-aligned flat faces: regular right triangles, no slivers);
  - MC33 rotated after extraction (no longer on the grid: the sliver statistic must carry it);
  - MC33 decimated to 10 % of its faces by igl's shortest-edge collapse;
  - a triangulated voxel-face surface (all quads split in two), as it is (on the grid: MC of a
    binary volume, accepted) and randomly rotated (what a quad-dominant remesh is: refused).
Writes experiments/results/input_kind.md with the command and commit, and fails (exit 1) if the
thresholds in prs_jax/mesh/host.py misclassify any case.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import igl
import numpy as np
import trimesh

from prs_jax.coarse import make_coarse, random_rotation
from prs_jax.mesh.host import MAX_LONG_EDGE_RATIO, MIN_GRID_ALIGNED_FRACTION, MIN_SLIVER_ANGLE_FRACTION, input_profile
from prs_jax.results import write_markdown
from prs_jax.shapes import generate_shape, split_seed


def voxel_face_surface(verts, faces, resolution):
    """Boundary of the occupied voxels, each square face split into two triangles."""
    tm = trimesh.Trimesh(verts, faces, process=False)
    pitch = float(np.max(tm.extents)) / resolution
    vox = tm.voxelized(pitch).fill()
    box = vox.as_boxes()
    box.merge_vertices()
    return np.asarray(box.vertices), np.asarray(box.faces)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=8)
    ap.add_argument("--out", default="experiments/results/input_kind.md")
    args = ap.parse_args(argv)
    rows = defaultdict(list)      # case -> [(ratio, slivers, accepted)]
    expect = {}
    for i in range(args.shapes):
        seed = split_seed("val", i)
        shape = generate_shape(seed)
        for res in (48, 96, 192):
            c = make_coarse(shape, seed=seed, resolution=res, collapse_fraction=None)
            v, f = np.asarray(c.verts), np.asarray(c.faces)
            rows[f"MC33 {res} voxels"].append(input_profile(v, f))
            expect[f"MC33 {res} voxels"] = True
            lam = float(c.voxel_size)
            jitter = np.random.default_rng(seed).normal(0, 0.1 * lam / np.sqrt(3), v.shape)
            rows[f"MC33 {res} voxels + 0.1λ jitter"].append(input_profile(v + jitter, f))
            expect[f"MC33 {res} voxels + 0.1λ jitter"] = True
            if res == 96:
                rot = random_rotation(seed + 1)
                rows["MC33 96 rotated after extraction"].append(input_profile(v @ rot.T, f))
                expect["MC33 96 rotated after extraction"] = True
                a = make_coarse(shape, seed=seed, resolution=res, rotate=False, collapse_fraction=None)
                rows["MC33 96 of the unrotated shape"].append(input_profile(a.mc_verts, a.mc_faces))
                expect["MC33 96 of the unrotated shape"] = True
                target = max(int(0.1 * len(f)), 4)
                dv, df, *_ = igl.decimate(v, f.astype(np.int32), target)
                rows["MC33 96 decimated to 10 %"].append(input_profile(dv, df))
                expect["MC33 96 decimated to 10 %"] = False
        rows["CAD tessellation (GT)"].append(input_profile(shape.verts, shape.faces))
        expect["CAD tessellation (GT)"] = False
        qv, qf = voxel_face_surface(shape.verts, shape.faces, 48)
        rows["voxel-face surface, on its grid"].append(input_profile(qv, qf))
        expect["voxel-face surface, on its grid"] = True
        rows["voxel-face surface rotated (quad mesh)"].append(
            input_profile(qv @ random_rotation(seed + 2).T, qf))
        expect["voxel-face surface rotated (quad mesh)"] = False
        print(f"shape {i + 1}/{args.shapes} ({shape.name}) done", flush=True)
    lines = ["| input | shapes | long-edge ratio (min-max) | slivers % (min-max) | grid-aligned % (min-max) | "
             "accepted | expected |", "|---|---|---|---|---|---|---|"]
    wrong = 0
    for case, profs in rows.items():
        r = np.array([p.long_edge_ratio for p in profs])
        s = 100 * np.array([p.sliver_angle_fraction for p in profs])
        g = 100 * np.array([p.grid_aligned_fraction for p in profs])
        acc = sum(p.looks_like_marching_cubes for p in profs)
        want = len(profs) if expect[case] else 0
        wrong += abs(acc - want)
        lines.append(f"| {case} | {len(profs)} | {r.min():.2f}-{r.max():.2f} | "
                     f"{s.min():.1f}-{s.max():.1f} | {g.min():.0f}-{g.max():.0f} | {acc}/{len(profs)} | "
                     f"{'all' if expect[case] else 'none'} |")
    desc = (f"Thresholds: long-edge ratio (p99 / median edge length) <= {MAX_LONG_EDGE_RATIO}, "
            f"and (corner angles below 20° >= {100 * MIN_SLIVER_ANGLE_FRACTION:.0f} % or vertices on shared "
            f"grid planes >= {100 * MIN_GRID_ALIGNED_FRACTION:.0f} %). Validation-split "
            f"generated shapes only. Misclassified: {wrong}.")
    text = write_markdown(args.out, "Input kind: which meshes look like marching cubes", desc,
                          "\n".join(lines))
    print(text)
    return 1 if wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
