"""Source of the notebooks: ``python notebooks/build_notebooks.py`` rewrites the .ipynb files.

The notebooks are kept with outputs stripped; their cells live here so that diffs are readable.
Each runs top to bottom on 2 CPU cores in a few minutes with the small defaults of its first
(parameter) cell, and the test suite executes all four (``tests/test_notebooks.py``).
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

SETUP = '''import os, sys, json, time
from pathlib import Path
import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
from IPython.display import Image, display, Markdown
REPO = Path.cwd() if (Path.cwd() / "prs_jax").exists() else Path.cwd().parent
SHARED = REPO.parent / "shared" / "data"
OUT = Path(os.environ.get("PRS_NOTEBOOK_OUT", REPO / "notebook_out")); OUT.mkdir(exist_ok=True)
quiet = lambda *a, **k: None'''

PROVIDERS = '''from prs_jax.priors import PriorsError, load_priors_dir
from prs_jax.priors.providers import LearnedProvider, OracleProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
try:
    field_priors, flip_prior = load_priors_dir("default")
    learned = LearnedProvider(field_priors, flip_prior)
    print("shipped priors:", [p[2].task for p in field_priors] + [flip_prior[2].task])
except PriorsError as exc:
    learned = None
    print("no shipped priors (", exc, ") - the notebook shows the oracle only")'''


def table(rows_var="rows"):
    return f'''from prs_jax.metrics import format_table
display(Markdown(format_table({rows_var}, ["FN_2l", "F_2l", "FN_inf", "F_inf", ("chamfer", "min")])))'''


def quickstart():
    return [
        new_markdown_cell("# 01 · Quickstart\n\nLoad a mesh, extract its MC33 mesh, remesh it "
                          "with the shipped priors (and the ground-truth oracle), and compare "
                          "renders coloured by normal error and the surface measures."),
        new_code_cell("# parameters (scale up for nicer pictures)\nRESOLUTION = 64      # voxels "
                      "along the longest side\nSHAPE_INDEX = 0      # test-split shape\n"
                      "REAL_MESH = 'abc/abc6.stl'   # from ../shared/data, used when present\n"
                      "SAMPLES = 60_000"),
        new_code_cell(SETUP),
        new_code_cell(PROVIDERS),
        new_code_cell('''from prs_jax.coarse import make_coarse
from prs_jax.metrics import surface_measures
from prs_jax.metrics.render import save_error_figure
from prs_jax.shapes import generate_shape, split_seed, load_mesh_with_dihedral_features

def run_case(shape, label):
    c = make_coarse(shape, seed=0, resolution=RESOLUTION, collapse_fraction=None)
    gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
    meshes = {"MC33": (c.mc_verts, c.mc_faces)}
    for name, prov in [("PRS", learned), ("PRS-oracle", OracleProvider(*gt))]:
        if prov is None:
            continue
        t0 = time.perf_counter()
        out = remesh(c.mc_verts, c.mc_faces, prov, RemeshConfig(voxel_size=c.voxel_size), log=quiet)
        print(f"{label} {name}: {time.perf_counter() - t0:.1f} s, report snap/flip/post applied:",
              out["report"]["snap"]["applied"], out["report"]["flip"]["applied"],
              out["report"]["post"]["applied"])
        meshes[name] = (out["verts"], out["faces"])
    rows = []
    for name, (v, f) in meshes.items():
        m = surface_measures(v, f, *gt, c.voxel_size, n_samples=SAMPLES)
        rows.append(dict(method=name, **{k: m[k] for k in ("FN_2l", "F_2l", "FN_inf", "F_inf", "chamfer")}))
    path = OUT / f"quickstart_{label}.png"
    save_error_figure(path, meshes, (c.gt_verts, c.gt_faces), title=f"{label}: normal error 5-20 deg")
    return rows, path

shape = generate_shape(split_seed("test", SHAPE_INDEX))
rows, fig = run_case(shape, shape.name)
display(Image(str(fig)))'''),
        new_code_cell(table()),
        new_markdown_cell("## A real CAD mesh (ABC), when `../shared/data` is present"),
        new_code_cell('''real = SHARED / REAL_MESH
if real.exists():
    shape = load_mesh_with_dihedral_features(real)
    rows_real, fig = run_case(shape, real.stem)
    display(Image(str(fig)))
    display(Markdown(format_table(rows_real, ["FN_2l", "F_2l", "FN_inf", "F_inf", ("chamfer", "min")])))
else:
    print(f"{real} not found: skipping the real mesh")'''),
    ]


def stages():
    return [
        new_markdown_cell("# 02 · The pipeline one stage at a time\n\nPatches, predicted fields "
                          "next to the ground truth, the snapped mesh, predicted surface "
                          "improvement, each flip set and the postprocess, with stage reports."),
        new_code_cell("RESOLUTION = 64\nSHAPE_INDEX = 1\nN_SETS = 2"),
        new_code_cell(SETUP),
        new_code_cell(PROVIDERS),
        new_code_cell('''from prs_jax.coarse import make_coarse
from prs_jax.shapes import generate_shape, split_seed
from prs_jax.remesh.pipeline import FeatureFields, prepare
from prs_jax.fields import distance_direction_to_feature, feature_segments
shape = generate_shape(split_seed("test", SHAPE_INDEX))
c = make_coarse(shape, seed=0, resolution=RESOLUTION, collapse_fraction=None)
lam = c.voxel_size
v, f, lam, prep_report = prepare(c.mc_verts, c.mc_faces, RemeshConfig(voxel_size=lam), log=print)
print(json.dumps(prep_report, indent=1, default=float))'''),
        new_markdown_cell("## Patches"),
        new_code_cell('''from mpl_toolkits.mplot3d.art3d import Poly3DCollection
from prs_jax.priors.inference import InferenceConfig, dense_patches
patches = dense_patches(v, f, lam, InferenceConfig())
owner = np.full(len(f), -1)
for i, p in enumerate(patches):
    owner[p.face_ids[owner[p.face_ids] < 0]] = i
print(len(patches), "patches; faces per patch (median):", int(np.median([len(p.face_ids) for p in patches])))

def draw(ax, verts, faces, colors, title):
    ax.add_collection3d(Poly3DCollection(verts[faces], facecolors=colors, linewidths=0))
    lo, hi = verts.min(0), verts.max(0); c0, h = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c0[0]-h, c0[0]+h); ax.set_ylim(c0[1]-h, c0[1]+h); ax.set_zlim(c0[2]-h, c0[2]+h)
    ax.set_axis_off(); ax.set_title(title)

fig = plt.figure(figsize=(6, 6)); ax = fig.add_subplot(projection="3d")
draw(ax, v, f, plt.cm.tab20(owner % 20), "patches (first owner)")
fig.savefig(OUT / "stages_patches.png", dpi=80); plt.close(fig); display(Image(str(OUT / "stages_patches.png")))'''),
        new_markdown_cell("## Predicted distance and direction fields next to the ground truth"),
        new_code_cell('''segs = feature_segments(c.gt_verts, c.gt_feature_edges)
d_gt, r_gt, q_gt = distance_direction_to_feature(v, segs, lam)
fields = learned.fields(v, f, lam) if learned else FeatureFields(distance=d_gt, direction=r_gt)
d_hat = fields.learned_distance if fields.learned_distance is not None else fields.distance
fig = plt.figure(figsize=(12, 6))
for k, (d, title) in enumerate([(d_gt, "GT distance (λ)"), (d_hat, "predicted distance (λ)")]):
    ax = fig.add_subplot(1, 2, k + 1, projection="3d")
    draw(ax, v, f, plt.cm.viridis(np.clip(d[f].mean(1) / 4, 0, 1)), title)
fig.savefig(OUT / "stages_fields.png", dpi=80); plt.close(fig); display(Image(str(OUT / "stages_fields.png")))
from prs_jax.metrics import distance_field_measures, snap_target_error
measures = distance_field_measures(d_hat, d_gt, voxel_size=1.0)
print("distance measures:", measures)
# the learned distance is the network's own output (not the band-gated one the snap uses)
assert not learned or measures["recall"] > 0, "the predicted distance finds no vertex near a feature"
near = d_gt <= 2
err = np.linalg.norm(v + (fields.distance * lam)[:, None] * fields.direction - q_gt, axis=1) / lam
print(f"snap-target error near features: median {np.median(err[near]):.3f} λ, "
      f"q90 {np.quantile(err[near], 0.9):.3f} λ")'''),
        new_markdown_cell("## The near-feature band: which vertices the refinement fits\n\n"
                          "What the remeshing needs most from the fields prior is which vertices lie within 2λ "
                          "of a feature. Left: the truth; middle: the prior's decision (its band head's "
                          "P ≥ threshold, or d̂ ≤ 2λ for a prior without one); right: the vertices the "
                          "refinement gave a target."),
        new_code_cell('''near_hat = fields.stats.get("near", d_hat <= 2) if learned else d_gt <= 2
refined = fields.refined if fields.refined is not None else np.zeros(len(v), bool)
fig = plt.figure(figsize=(15, 5))
for k, (m, title) in enumerate([(d_gt <= 2, "GT band (d ≤ 2λ)"), (near_hat, "predicted band"),
                                (refined, "refined targets")]):
    ax = fig.add_subplot(1, 3, k + 1, projection="3d")
    draw(ax, v, f, np.where(m[f].any(1)[:, None], [0.85, 0.2, 0.15, 1.0], [0.75, 0.75, 0.8, 1.0]), title)
fig.savefig(OUT / "stages_band.png", dpi=80); plt.close(fig); display(Image(str(OUT / "stages_band.png")))
gt_near = d_gt <= 2
print(f"band recall {near_hat[gt_near].mean():.3f}, FPR {near_hat[~gt_near].mean():.4f}, "
      f"refined share of GT-near vertices {refined[gt_near].mean():.3f}")'''),
        new_markdown_cell("## Snap"),
        new_code_cell('''import jax, jax.numpy as jnp
from prs_jax.mesh import allocate, compute_topology
from prs_jax.remesh.snap import snap_vertices
mesh = allocate(v, f)
vc = mesh.vert_capacity
pad = lambda a, fill: np.concatenate([a, np.full((vc - len(a),) + a.shape[1:], fill, a.dtype)])
snapped, snap_report = snap_vertices(mesh, compute_topology(mesh), jnp.asarray(pad(fields.distance, 4.0)),
                                     jnp.asarray(pad(fields.direction, 0.0)), voxel_size=lam)
print("snap report:", snap_report.to_dict())'''),
        new_markdown_cell("## Predicted surface improvement and the flip sets"),
        new_code_cell('''from prs_jax.remesh.flip import flip_set
from prs_jax.remesh.pipeline import aligned_scores
provider = learned if learned else OracleProvider(c.gt_verts, c.gt_faces, c.gt_feature_edges)
sv, sf = snapped.to_numpy()
edges, scores = provider.improvement(sv, sf, lam)
thr = provider.flip_threshold
print(f"{int((scores > thr).sum())} of {len(edges)} edges predicted to improve (score > {thr})")
def improvement_fn(m, topology):
    mv, mf = m.to_numpy(); e, s = provider.improvement(mv, mf, lam)
    return jnp.asarray(aligned_scores(e, s, topology))
current = snapped
for k in range(N_SETS):
    current, rep = flip_set(current, improvement_fn, threshold=thr)
    print(f"flip set {k + 1}:", rep.to_dict())'''),
        new_markdown_cell("## Postprocess and the final comparison"),
        new_code_cell('''from prs_jax.remesh.postprocess import postprocess
from prs_jax.metrics import surface_measures
from prs_jax.metrics.render import save_error_figure
final, post_report = postprocess(current)
print("postprocess:", post_report.to_dict())
meshes = {"MC33": (c.mc_verts, c.mc_faces), "snapped": snapped.to_numpy(), "flipped": current.to_numpy(),
          "final": final.to_numpy()}
gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
rows = []
for name, (mv, mf) in meshes.items():
    m = surface_measures(mv, mf, *gt, lam, n_samples=50_000)
    rows.append(dict(method=name, **{k: m[k] for k in ("FN_2l", "F_2l", "FN_inf", "F_inf", "chamfer")}))
save_error_figure(OUT / "stages_final.png", meshes, (c.gt_verts, c.gt_faces))
display(Image(str(OUT / "stages_final.png")))'''),
        new_code_cell(table()),
        new_markdown_cell("## The default pipeline: the feature-aware collapse\n\n`remesh()` runs the same "
                          "stages after a collapse on the dense mesh the priors saw: every collapse is checked "
                          "on its own, so flat regions thin out, thin walls and curved parts stay dense, and "
                          "the vertices on both sides of a crease merge onto it. The `stage_callback` shows "
                          "the mesh after each stage."),
        new_code_cell('''seen = {}
out = remesh(c.mc_verts, c.mc_faces, provider, RemeshConfig(voxel_size=lam), log=print,
             stage_callback=lambda name, sv, sf: seen.setdefault(name, (sv, sf)))
col = out["report"]["collapse"]
print("faces after each stage:", {k: len(sf) for k, (sv, sf) in seen.items()})
print("collapse:", {k: col[k] for k in ("input_faces", "faces", "applied", "rounds", "rejected")})
assert len(out["faces"]) < len(c.mc_faces)       # the default output is smaller than its input
fig = plt.figure(figsize=(13, 4.5))
views = [("MC33 input", (c.mc_verts, c.mc_faces)), ("after the collapse", seen["collapse"]),
         ("PRS output", (out["verts"], out["faces"]))]
for i, (name, (mv, mf)) in enumerate(views):
    ax = fig.add_subplot(1, 3, i + 1, projection="3d")
    ax.add_collection3d(Poly3DCollection(mv[mf], facecolors="0.85", edgecolors="0.2", linewidths=0.15))
    lo, hi = mv.min(0), mv.max(0); c0, h = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c0[0]-h, c0[0]+h); ax.set_ylim(c0[1]-h, c0[1]+h); ax.set_zlim(c0[2]-h, c0[2]+h)
    ax.set_axis_off(); ax.set_title(f"{name}: {len(mf)} faces")
fig.tight_layout(); fig.savefig(OUT / "stages_collapse.png", dpi=90); plt.close(fig)
display(Image(str(OUT / "stages_collapse.png")))'''),
    ]


def train_tiny():
    return [
        new_markdown_cell("# 03 · Train a tiny prior on the CPU\n\nGenerate a small dataset, "
                          "train a tiny DGCNN for a few minutes, plot the loss and the field "
                          "measures, and use it in place of the shipped field prior."),
        new_code_cell("N_SHAPES = 6          # training shapes\nRESOLUTION = (48, 64)\n"
                      "STEPS = 300\nSEED = 0"),
        new_code_cell(SETUP),
        new_code_cell('''from prs_jax.patches.dataset import DataConfig, make_dataset
data_dir = OUT / "tiny_data"
t0 = time.perf_counter()
res = make_dataset(data_dir, split="train", n_shapes=N_SHAPES,
                   config=DataConfig(resolution_range=RESOLUTION), progress=None)
print(res, f"{time.perf_counter() - t0:.0f} s")'''),
        new_code_cell('''from prs_jax.train.config import TrainConfig
from prs_jax.train.trainer import Trainer
from prs_jax.train.evaluate import export_weights
cfg = TrainConfig(task="joint", data_dir=str(data_dir), seed=SEED,
                  model=dict(depth=2, width=32, k=12, dynamic=False, factored=True, use_normals=True, head_width=32),
                  batch_size=4, num_steps=STEPS, log_every=25, eval_every=100, eval_batches=4,
                  checkpoint_every=100, val_fraction=0.2)
workdir = OUT / "tiny_run"
trainer = Trainer(cfg, str(workdir), print_fn=lambda *a, **k: None)
t0 = time.perf_counter()
result = trainer.train()
print(result["step"], "steps in", f"{time.perf_counter() - t0:.0f} s")
card = export_weights(str(workdir), str(workdir / "fields.msgpack"))'''),
        new_code_cell('''rec = json.loads((workdir / "metrics.json").read_text())
tr = [(r["step"], r["loss"]) for r in rec if r["split"] == "train"]
va = [(r["step"], r["loss"]) for r in rec if r["split"] == "val"]
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot(*zip(*tr), label="train"); ax.plot(*zip(*va), "o-", label="val")
ax.set_xlabel("step"); ax.set_ylabel("loss"); ax.set_yscale("log"); ax.legend()
fig.savefig(OUT / "tiny_loss.png", dpi=80); plt.close(fig); display(Image(str(OUT / "tiny_loss.png")))'''),
        new_code_cell('''from prs_jax.train.data import ShardDataset
from prs_jax.train.evaluate import evaluate, load_priors
tiny = load_priors(str(workdir / "fields.msgpack"))
measures = evaluate([tiny], ShardDataset(str(data_dir), split="val", val_fraction=0.2, seed=SEED), max_batches=4)
print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in measures.items()}, indent=1))'''),
        new_markdown_cell("## Use it in place of the shipped field prior"),
        new_code_cell('''from prs_jax.coarse import make_coarse
from prs_jax.metrics import surface_measures
from prs_jax.priors.providers import LearnedProvider
from prs_jax.remesh.pipeline import RemeshConfig, remesh
from prs_jax.priors import PriorsError, load_priors_dir
from prs_jax.shapes import generate_shape, split_seed
try:
    _, flip_prior = load_priors_dir("default")
except PriorsError:
    flip_prior = None
c = make_coarse(generate_shape(split_seed("test", 2)), seed=0, resolution=48, collapse_fraction=None)
prov = LearnedProvider([tiny], flip_prior)
out = remesh(c.mc_verts, c.mc_faces, prov,
             RemeshConfig(voxel_size=c.voxel_size, flip=flip_prior is not None), log=print)
gt = (c.gt_verts, c.gt_faces, c.gt_feature_edges)
for name, (mv, mf) in {"MC33": (c.mc_verts, c.mc_faces), "PRS (tiny prior)": (out["verts"], out["faces"])}.items():
    m = surface_measures(mv, mf, *gt, c.voxel_size, n_samples=40_000)
    print(f"{name:>18}: FN_2l {m['FN_2l']:.1f}  F_2l {m['F_2l']:.1f}")'''),
    ]


def ablation():
    return [
        new_markdown_cell("# 04 · Ablations from the results tables\n\nReads the CSV tables in "
                          "`experiments/results/` and plots the measures versus the number of "
                          "flip sets (the paper's Figure 3) and the stage ablation (Table 4)."),
        new_code_cell("RESULTS = 'experiments/results'"),
        new_code_cell(SETUP),
        new_code_cell('''import csv
def read(name):
    path = REPO / RESULTS / name
    if not path.exists():
        print(f"{path} missing: run the experiment named in docs"); return []
    with open(path) as fh:
        return list(csv.DictReader(fh))
stage_rows = read("oracle_ceiling.csv")
methods = list(dict.fromkeys(r["method"] for r in stage_rows))
means = {m: {k: np.mean([float(r[k]) for r in stage_rows if r["method"] == m]) for k in ("FN_2l", "F_2l")}
         for m in methods}
if means:
    fig, ax = plt.subplots(figsize=(9, 4))
    x = np.arange(len(methods))
    ax.bar(x - 0.2, [means[m]["FN_2l"] for m in methods], 0.4, label="normals F (2λ)")
    ax.bar(x + 0.2, [means[m]["F_2l"] for m in methods], 0.4, label="distance F (2λ)")
    ax.set_xticks(x, methods, rotation=30, ha="right"); ax.set_ylim(50, 100); ax.legend()
    ax.set_title("stage ablation with ground-truth fields (Table 4)")
    fig.tight_layout(); fig.savefig(OUT / "ablation_stages.png", dpi=80); plt.close(fig)
    display(Image(str(OUT / "ablation_stages.png")))'''),
        new_code_cell('''flip_rows = read("flip_sets.csv")
if flip_rows:
    fig, ax = plt.subplots(figsize=(6, 4))
    for prov in sorted(set(r["provider"] for r in flip_rows)):
        sets = sorted(set(int(r["flip_sets"]) for r in flip_rows if r["provider"] == prov))
        for key, style in (("FN_2l", "-o"), ("F_2l", "--s")):
            ys = [np.mean([float(r[key]) for r in flip_rows
                           if r["provider"] == prov and int(r["flip_sets"]) == s]) for s in sets]
            ax.plot(sets, ys, style, label=f"{prov} {key}")
    ax.set_xlabel("number of flip sets"); ax.set_ylabel("F-score within 2λ (%)"); ax.legend()
    ax.set_title("measures versus flip sets (Figure 3)")
    fig.tight_layout(); fig.savefig(OUT / "ablation_flip_sets.png", dpi=80); plt.close(fig)
    display(Image(str(OUT / "ablation_flip_sets.png")))'''),
    ]


def main():
    for name, cells in [("01_quickstart", quickstart()), ("02_stages", stages()),
                        ("03_train_tiny", train_tiny()), ("04_ablation", ablation())]:
        for i, cell in enumerate(cells):
            cell.id = f"{name[:2]}-{i:02d}"      # stable ids: a rebuild changes only what changed
        nb = new_notebook(cells=cells)
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                     "language": "python"}
        nbformat.write(nb, HERE / f"{name}.ipynb")
        print("wrote", HERE / f"{name}.ipynb")


if __name__ == "__main__":
    main()
