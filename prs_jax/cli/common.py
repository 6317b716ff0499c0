"""Helpers the subcommands share: argument types, output-path checks, the priors provider."""

from __future__ import annotations

import os

from prs_jax.cli.errors import CLIError


def load_config_module(spec: str):
    """(module, function name) of a config spec: ``path/to/config.py`` or ``module.path``,
    optionally ``:function`` (default get_config). Raises CLIError (one line)."""
    import importlib
    from pathlib import Path

    target, _, fn = spec.partition(":")
    fn = fn or "get_config"
    if target.endswith(".py"):
        path = Path(target)
        if not path.exists():
            raise CLIError(f"config file {path} does not exist")
        from prs_jax.train.config import load_config_file

        module = load_config_file(path)
    else:
        try:
            module = importlib.import_module(target)
        except ModuleNotFoundError as exc:
            raise CLIError(f"cannot import config module {target!r}: {exc}") from None
    if not hasattr(module, fn):
        raise CLIError(f"config {target} has no function {fn}()")
    return module, fn


def _load_config(spec: str, data_dir: str | None):
    """The TrainConfig of a config spec (see :func:`load_config_module`)."""
    module, fn = load_config_module(spec)
    return getattr(module, fn)(data_dir=data_dir or "")


def _collapse_fraction(text: str):
    """argparse type of ``--collapse``: ``none`` or a fraction of the faces in (0, 1]."""
    import argparse

    if text.strip().lower() == "none":
        return "none"
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (0.0 < value <= 1.0):
        raise argparse.ArgumentTypeError(f"expected 'none' or a fraction of the faces in (0, 1], got {text!r}")
    return value


def _remesh_collapse(args):
    """``RemeshConfig.collapse`` from ``--collapse`` / ``--no-collapse`` (default: the
    feature-aware collapse to 0.33 of the faces)."""
    from prs_jax.remesh.collapse import CollapseConfig

    if args.no_collapse or args.collapse == "none":
        return None
    if args.collapse is None:
        return CollapseConfig()       # the pipeline skips it on a mesh the uniform collapse collapsed
    return CollapseConfig(face_fraction=float(args.collapse))


def _jobs_arg(text: str):
    """argparse type of ``--jobs``: ``auto`` or an integer >= 1."""
    if text.strip().lower() == "auto":
        return "auto"
    return _positive_int(text)


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (one-line usage error otherwise)."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _check_output_path(out, *, inputs=()):
    """Fail fast (before any heavy work) on outputs that cannot be written."""
    from pathlib import Path

    from prs_jax.mesh.io import SUPPORTED_SUFFIXES

    out = Path(out)
    if out.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise CLIError(f"{out}: unsupported output format '{out.suffix}'; "
                           f"use one of {', '.join(SUPPORTED_SUFFIXES)}")
    folder = out.parent if str(out.parent) else Path(".")
    _check_folder(folder, out)
    if not os.access(folder, os.W_OK):
        raise CLIError(f"{out}: output folder {folder} is not writable")
    for p in inputs:
        if Path(p).resolve() == out.resolve():
            raise CLIError(f"{out}: refusing to overwrite the input; choose another output")


def _check_folder(folder, what, *, may_create: bool = False) -> None:
    """One-line errors for an output folder that is a file, sits below a file, or is missing
    (``may_create``: a missing folder whose parent exists is made later)."""
    from pathlib import Path

    folder = Path(folder)
    for part in [folder, *folder.parents]:
        if part.exists() and not part.is_dir():
            raise CLIError(f"{what}: {part} is a file, not a folder; choose another output")
        if part.exists():
            break
    if not folder.is_dir() and not may_create:
        raise CLIError(f"{what}: output folder {folder} does not exist")


def make_provider(args, log):
    from prs_jax.priors import PriorsError, load_priors_dir
    from prs_jax.priors.providers import LearnedProvider, OracleProvider

    if args.priors == "oracle":
        if not args.gt:
            raise CLIError("--priors oracle needs --gt GT_MESH (features by dihedral angle)")
        from prs_jax.shapes import load_mesh_with_dihedral_features

        try:
            gt = load_mesh_with_dihedral_features(args.gt, angle_deg=args.gt_angle)
        except ValueError as exc:
            raise CLIError(str(exc).splitlines()[0]) from None
        return OracleProvider(gt.verts, gt.faces, gt.feature_edges)
    try:
        # the default flip scores (the bending drop) need no flip prior
        fields, flip = load_priors_dir(args.priors, need_flip=not args.no_flip and args.flip_scores != "bending")
    except PriorsError as exc:
        raise CLIError(str(exc)) from None
    return LearnedProvider(fields, flip, refine=not args.no_refine, flip_scores=args.flip_scores,
                           tta=args.tta, progress=log, show_progress=not getattr(args, "quiet", False))


def _enable_jax() -> None:
    """The persistent compilation cache, set before the first compilation (``prs remesh`` is
    registered with ``uses_jax=False`` so that its input check runs before jax is imported)."""
    from prs_jax.runtime import enable_compilation_cache

    enable_compilation_cache()


def _namespace_copy(args, **changes):
    """A copy of an argparse namespace with some attributes replaced."""
    import argparse

    return argparse.Namespace(**{**vars(args), **changes})


def _expand_inputs(items) -> list:
    """Files as given, folders as the mesh files below them (sorted)."""
    from pathlib import Path

    from prs_jax.mesh.io import SUPPORTED_SUFFIXES

    files = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in SUPPORTED_SUFFIXES)
            if not found:
                raise CLIError(f"{p}: folder holds no mesh file ({', '.join(SUPPORTED_SUFFIXES)})")
            files.extend(found)
        else:
            files.append(p)   # a missing file is reported by the run, as a failed row
    return files
