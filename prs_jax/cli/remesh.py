"""`prs remesh`: one file or a batch."""

from __future__ import annotations

from prs_jax.cli.batch import _remesh_batch
from prs_jax.cli.common import _check_output_path, _collapse_fraction, _expand_inputs, _jobs_arg, _positive_int
from prs_jax.cli.errors import CLIError
from prs_jax.cli.single import _remesh_one


def _cmd_remesh(args) -> int:
    from pathlib import Path

    if args.flip_sets < 0:
        raise CLIError("--flip-sets must be >= 0")
    if args.tta < 1:
        raise CLIError(f"--tta must be at least 1 (1 = no test-time augmentation), not {args.tta}")
    inputs = _expand_inputs(args.input)
    out = Path(args.output)
    single = len(args.input) == 1 and not Path(args.input[0]).is_dir() and out.suffix != ""
    if single and getattr(args, "ray", None):
        raise CLIError("--ray runs batches: give an output folder (-o OUTDIR) for the inputs")
    if single:
        _check_output_path(out, inputs=inputs)
        for extra in (args.report, args.save_fields):
            if extra and not Path(extra).parent.is_dir() and str(Path(extra).parent):
                raise CLIError(f"{extra}: folder does not exist")
        _remesh_one(args, inputs[0], out, report=args.report, save_fields=args.save_fields)
        return 0
    return _remesh_batch(args, inputs, out)


def register(sub) -> None:
    r = sub.add_parser("remesh", help="reconstruct sharp features of a coarse mesh")
    r.add_argument("input", nargs="+",
                   help="input mesh (typically marching cubes of an SDF); several files or folders "
                        "make a batch")
    r.add_argument("-o", "--output", required=True,
                   help="output mesh (any supported format), or the output folder of a batch")
    r.add_argument("--skip-existing", action="store_true",
                   help="batch: skip inputs that OUTDIR/summary.csv lists as done with the same settings "
                        "and priors and whose output exists (resume an interrupted batch)")
    r.add_argument("--jobs", type=_jobs_arg, default="auto",
                   help="batch: meshes remeshed in parallel, one process each on its share of the cores "
                        "(default auto: one per core, as far as the batch's size and the free memory "
                        "pay for one; the outputs are the same for every count)")
    r.add_argument("--ray", metavar="ADDRESS",
                   help="batch: run each mesh as a task on this Ray cluster (host:port; optional extra "
                        "[ray]; inputs and outputs travel as bytes, so no shared file system is needed)")
    r.add_argument("--format", default="ply", help="batch: output format (default ply)")
    r.add_argument("--voxel-size", type=float, default=None,
                   help="λ, the grid spacing of the input (default: estimated from edge lengths)")
    r.add_argument("--priors", default="default",
                   help="'default' (shipped weights), a weights folder, or 'oracle' (needs --gt)")
    r.add_argument("--gt", help="ground-truth mesh for --priors oracle")
    r.add_argument("--gt-angle", type=float, default=30.0,
                   help="dihedral angle of GT sharp edges, degrees (default 30)")
    r.add_argument("--flip-sets", type=int, default=2)
    r.add_argument("--collapse", type=_collapse_fraction, default=None, metavar="FRACTION|none",
                   help="the feature-aware edge collapse after the priors: stop once this fraction of "
                        "the faces is left (the paper: 0.33; each collapse is checked on its own, so thin "
                        "walls and curved parts stay denser); default 0.33 (not after a uniform collapse that ran); "
                        "'none' keeps every input vertex")
    r.add_argument("--no-collapse", action="store_true", help="the same as --collapse none")
    r.add_argument("--uniform-collapse", type=float, default=None, metavar="FRACTION",
                   help="the paper's uniform short-edge collapse before the priors, to this fraction "
                        "of the faces (the paper: 0.33); skipped where it would move the surface off "
                        "the input")
    r.add_argument("--no-guard", action="store_true",
                   help="switch off the do-no-harm guard (regions where the output leaves the input "
                        "are otherwise redone with their vertices frozen)")
    r.add_argument("--passes", type=_positive_int, default=1,
                   help="snap/flip/postprocess passes (beyond the paper; each later pass reruns the priors "
                        "on the previous output, so it costs about as much as the first)")
    r.add_argument("--no-resnap", action="store_true",
                   help="snap once (the paper): by default the vertices the snap's invariants refused "
                        "try again after the flips and after the postprocess (same targets, no priors)")
    r.add_argument("--no-warmup", action="store_true",
                   help="compile each edit stage when it is first called, instead of in the background "
                        "while the priors run (same output; for timing comparisons)")
    r.add_argument("--snap-corners", action="store_true",
                   help="move the nearest vertex onto each feature corner the priors report (the oracle "
                        "reports GT corners; the shipped learned priors report none)")
    r.add_argument("--no-snap", action="store_true")
    r.add_argument("--no-flip", action="store_true")
    r.add_argument("--no-post", action="store_true")
    r.add_argument("--no-refine", action="store_true",
                   help="use the learned snap targets as they are (the paper's configuration)")
    r.add_argument("--flip-scores", choices=["bending", "learned", "both"], default="bending",
                   help="which edges the flip stage flips: where the flip lowers the mesh's total "
                        "absolute bending (default, no flip prior needed), where the flip prior says "
                        "so (the paper's configuration), or where either does")
    r.add_argument("--tta", type=int, default=1, metavar="N",
                   help="test-time augmentation: the fields priors also see every patch in N-1 random "
                        "rotations, averaged (default 1: off; costs N times the networks' time)")
    r.add_argument("--report", help="write the stage report (JSON) here")
    r.add_argument("--save-fields", help="write the fused fields and their mesh (npz) here")
    r.add_argument("--seed", type=int, default=0,
                   help="seeds the learned priors' patch covering (Poisson-disk patch seeds); "
                        "the same input and seed give the same output bytes")
    r.add_argument("--force", action="store_true",
                   help="remesh even an input that does not look like marching-cubes output "
                        "(a CAD tessellation, a decimated or remeshed mesh), which PRS may damage")
    r.add_argument("-q", "--quiet", action="store_true")
    r.set_defaults(func=_cmd_remesh, uses_jax=False)   # jax after the input check (_remesh_one)
