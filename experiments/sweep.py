"""Run a config's sweep() at a CPU-sized budget and tabulate the entries' validation measures.

    .venv/bin/python experiments/sweep.py experiments/configs/fields_cpu.py --data data/fields_train \
        --workdir runs/sweep_fields --steps 300 [--only k8 k16] [--seed 0] [--out TABLE.md] \
        [--val v64=data/val_v1_64 ...] [--baseline prs_jax/weights/fields.msgpack]

CONFIG is a config file or module, optionally ``:function`` (default get_config), as for
``prs train``; its module's ``sweep()`` lists the entries: dicts with an optional ``name``,
TrainConfig fields, and ``model`` (model keys, merged into the base config's model), applied by
:func:`prs_jax.train.config.apply_overrides` with ``num_steps = --steps``. Override keys that
are also parameters of the config function are passed to it as well (``tiny.get_config(task)``
then builds that task's model). An entry without a name gets one from its overrides (model keys
only where they differ from the base). Every entry is checked before anything trains: an unknown
key, a duplicate name or an unknown ``--only`` name is one line on stderr (exit 2).

Each entry trains in WORKDIR/<name> with the Trainer, which resumes from its checkpoints there,
so an interrupted sweep continues where it stopped. An entry is finished when its latest
checkpoint is at --steps (or beyond) or it stopped early; then it is not trained again, and
its row (WORKDIR/<name>/sweep_row.json, written after its evaluation) is reused while that
checkpoint and the config are unchanged. A larger --steps continues finished entries.

After each entry its best-validation params (the latest where there are none) are evaluated
by :func:`prs_jax.train.evaluate.evaluate` on the trainer's validation split (the config's
val_fraction and seed, eval_batches batches) and, with ``--val NAME=DIR ...``, on each of those
shard folders whole (held-out shapes at one resolution, say; their band AUROC, band FPR at recall
0.95, distance Recall(λ) / FPR(λ) and snap-target error go into the table as NAME.<measure>),
and one table, --out (default WORKDIR/sweep.md,
with a CSV beside it), is rewritten atomically, one row per finished entry. One line is printed
per entry; --verbose shows the trainer's lines too. Exit 1 when an entry failed (the others run).
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import re
import sys
import time
from pathlib import Path

from prs_jax import cli
from prs_jax.cli.common import load_config_module
from prs_jax.results import write_csv, write_markdown
from prs_jax.train.config import TrainConfig, apply_overrides

ROW_FILE = "sweep_row.json"
# table columns before the evaluator's measures (which follow in first-seen order)
COLUMNS = (("name", "name"), ("overrides", "overrides"), ("step", "steps"), ("wall_s", "wall s"),
           ("train_s", "train s"), ("train_loss", "train loss"), ("best_val_loss", "best val loss"))


class SweepError(Exception):
    """Bad input, reported as one line before anything trains."""


def _fmt_value(v) -> str:
    if isinstance(v, (list, tuple)):
        return "x".join(_fmt_value(x) for x in v)
    return "none" if v is None else str(v)


def _same(a, b) -> bool:
    """Equal once tuples and lists are alike (config.json stores tuples as lists)."""
    return json.loads(json.dumps(a)) == json.loads(json.dumps(b))


def override_parts(overrides: dict, base_model: dict) -> list[tuple[str, str]]:
    """(key, value) of what an entry changes; model keys as ``model.KEY``, only where they differ
    from the base config's model."""
    parts = []
    for key, value in overrides.items():
        if key == "name":
            continue
        if key == "model" and isinstance(value, dict):
            parts += [(f"model.{k}", _fmt_value(v)) for k, v in value.items()
                      if k not in base_model or not _same(base_model[k], v)]
        else:
            parts.append((key, _fmt_value(value)))
    return parts


def entry_name(overrides: dict, base_model: dict) -> str:
    """The entry's ``name``, else one from its overrides (``task=flip,depth=2``; ``base``)."""
    if overrides.get("name"):
        return str(overrides["name"])
    parts = [f"{k.removeprefix('model.')}={v}" for k, v in override_parts(overrides, base_model)]
    return re.sub(r"[^\w.=,+-]", "-", ",".join(parts)) or "base"


def build_entries(module, fn_name: str, *, data_dir: str, steps: int, seed: int | None) -> list[dict]:
    """[{'name', 'overrides', 'config'}] of every sweep() entry; SweepError on bad input."""
    if not hasattr(module, "sweep"):
        raise SweepError(f"config {module.__name__} has no sweep()")
    fn = getattr(module, fn_name)
    params = inspect.signature(fn).parameters
    entries, seen = [], {}
    for i, overrides in enumerate(module.sweep(), 1):
        if not isinstance(overrides, dict):
            raise SweepError(f"sweep() entry {i} is a {type(overrides).__name__}, not a dict of overrides")
        kwargs = {k: v for k, v in overrides.items() if k in params and k not in ("name", "data_dir")}
        try:
            base = fn(data_dir=data_dir, **kwargs)
        except (TypeError, ValueError) as exc:
            raise SweepError(f"sweep() entry {i}: {fn_name}({kwargs}) failed: {exc}") from None
        name = entry_name(overrides, base.model)
        where = f"sweep() entry {i} ({name!r})"
        if "/" in name or name in (".", ".."):
            raise SweepError(f"{where}: a name must be a plain folder name")
        if seed is not None:
            base = base.replace(seed=seed)
        try:
            config = apply_overrides(base, overrides).replace(num_steps=steps)
        except ValueError as exc:
            raise SweepError(f"{where}: {exc}") from None
        if name in seen:
            raise SweepError(f"{where}: name {name!r} is also entry {seen[name]}'s")
        seen[name] = i
        entries.append(dict(name=name, overrides=", ".join(f"{k}={v}" for k, v in override_parts(overrides, base.model))
                            or "(base)", config=config))
    return entries


def latest_checkpoint_step(run_dir: Path) -> int | None:
    """The newest step under run_dir/checkpoints (orbax names finished steps by their number;
    unfinished ones carry a tmp suffix)."""
    folder = run_dir / "checkpoints"
    steps = [int(p.name) for p in folder.iterdir() if p.name.isdigit()] if folder.is_dir() else []
    return max(steps) if steps else None


def check_run_dir(entry: dict, run_dir: Path) -> None:
    """A run dir that holds checkpoints of another config (other than num_steps) is an error:
    resuming it would mix two configs."""
    cfg_file = run_dir / "config.json"
    if latest_checkpoint_step(run_dir) is None or not cfg_file.exists():
        return
    old, new = json.loads(cfg_file.read_text()), json.loads(json.dumps(entry["config"].to_dict()))
    diff = [k for k in new if k != "num_steps" and old.get(k) != new[k]]
    if diff:
        k = diff[0]
        raise SweepError(f"entry {entry['name']!r}: {run_dir} holds a run of another config "
                         f"({k}: {old.get(k)!r} there, {new[k]!r} now); remove it or use another --workdir")


def cached_row(entry: dict, run_dir: Path, val=()) -> dict | None:
    """The saved row of a finished entry while its checkpoint, config and --val folders are
    unchanged."""
    path = run_dir / ROW_FILE
    if not path.exists():
        return None
    try:
        row = json.loads(path.read_text())
    except ValueError:
        return None
    if row.get("step") != latest_checkpoint_step(run_dir) or not _same(row.get("config"), entry["config"].to_dict()):
        return None
    if not _same(row.get("val", []), [list(v) for v in val]):
        return None
    return row


# the measures of each --val folder that go into the table (prefixed with the folder's name)
VAL_MEASURES = ("band_head_auroc", "band_head_fpr_at_target", "distance_recall", "distance_fpr",
                "snap_target_error_median")


def parse_val(specs) -> list[tuple[str, str]]:
    """``NAME=DIR`` pairs of --val; SweepError on a malformed pair, a repeated name or a folder
    without shards."""
    out = []
    for spec in specs or ():
        name, sep, folder = spec.partition("=")
        if not sep or not name or not folder or not re.fullmatch(r"[\w.-]+", name):
            raise SweepError(f"--val {spec!r}: expected NAME=DIR (NAME of letters, digits, '.', '-', '_')")
        if any(name == n for n, _ in out):
            raise SweepError(f"--val name {name!r} is given twice")
        if not sorted(Path(folder).glob("shard_*.npz")):
            raise SweepError(f"--val {name}: no shard_*.npz in {folder}")
        out.append((name, os.path.abspath(folder)))
    return out


def table_measures(measures: dict, prior, cfg: TrainConfig, val, *, calibrate: bool = True) -> dict:
    """``measures`` plus the VAL_MEASURES of ``prior`` on every --val folder (whole), as
    NAME.<measure>, less the list-valued ones (reliability tables stay out of the table)."""
    from prs_jax.train.data import ShardDataset
    from prs_jax.train.evaluate import evaluate

    out = dict(measures)
    for name, folder in val:
        extra = evaluate([prior], ShardDataset(folder, split="all"), batch_size=cfg.batch_size,
                         calibrate=calibrate, flip_threshold=cfg.flip_threshold)
        out.update({f"{name}.{k}": extra[k] for k in VAL_MEASURES if k in extra})
    return {k: v for k, v in out.items() if not isinstance(v, (list, tuple, dict))}


def baseline_row(path: str, cfg: TrainConfig, val=()) -> dict:
    """The row of an exported prior (``--baseline``, e.g. the weights a fine-tune starts from):
    the same measures as an entry's, on the same validation split and --val folders, with the
    head's own distances (an entry's params have no card, so theirs are raw too)."""
    from prs_jax.priors.weights import load_priors
    from prs_jax.train.data import ShardDataset
    from prs_jax.train.evaluate import evaluate

    t0 = time.perf_counter()
    prior = load_priors(path)
    split = ShardDataset(cfg.data_dir, split="val", val_fraction=cfg.val_fraction, seed=cfg.seed)
    measures = evaluate([prior], split, batch_size=cfg.batch_size, max_batches=cfg.eval_batches,
                        calibrate=False, flip_threshold=cfg.flip_threshold)
    measures = table_measures(measures, prior, cfg, val, calibrate=False)
    return dict(name=f"baseline: {Path(path).name}", overrides=f"exported prior {path}",
                wall_s=time.perf_counter() - t0, val_patches=len(split), **measures)


def run_entry(entry: dict, run_dir: Path, *, print_fn, val=()) -> dict:
    """Train (or resume) one entry to its budget, evaluate it (on the trainer's validation split
    and on every ``val`` folder, whole), save and return its row."""
    import jax  # after argument checks: a bad command line fails without importing jax
    from flax import serialization

    from prs_jax.train.evaluate import evaluate
    from prs_jax.train.trainer import Trainer

    cfg: TrainConfig = entry["config"]
    t0 = time.perf_counter()
    trainer = Trainer(cfg, str(run_dir), print_fn=print_fn)
    stopped = bool(cfg.patience) and trainer.bad_evals >= cfg.patience
    if trainer.step < cfg.num_steps and not stopped:
        stopped = trainer.train()["stopped_early"]
    params = jax.device_get(trainer.state["params"])
    best = run_dir / "best_params.msgpack"
    if best.exists():
        params = serialization.from_bytes(params, best.read_bytes())
    measures = evaluate([(trainer.model, params, cfg)], trainer.val_set, batch_size=cfg.batch_size,
                        max_batches=cfg.eval_batches, flip_threshold=cfg.flip_threshold)
    measures = table_measures(measures, (trainer.model, params, cfg), cfg, val)
    train = [r for r in trainer.records if r["split"] == "train"]
    row = dict(name=entry["name"], overrides=entry["overrides"], step=trainer.step, stopped_early=stopped,
               wall_s=time.perf_counter() - t0, train_s=trainer.train_seconds,
               train_loss=train[-1]["loss"] if train else math.nan,
               best_val_loss=trainer.best_val if math.isfinite(trainer.best_val) else math.nan,
               val_patches=len(trainer.val_set), **measures)
    (run_dir / ROW_FILE).write_text(json.dumps({**row, "config": cfg.to_dict(), "val": [list(v) for v in val]},
                                               indent=1))
    return row


def _cell(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "\\|")


def write_table(path: Path, rows: list[dict], *, description: str, argv, prog) -> None:
    """The sweep's markdown table (and a CSV beside it), rewritten atomically."""
    measures = []
    for r in rows:
        measures += [k for k in r if k not in measures and k not in dict(COLUMNS)
                     and k not in ("status", "stopped_early", "config", "val")]
    cols = list(COLUMNS) + [(k, k) for k in measures] + [("stopped_early", "early stop")]
    if any("status" in r for r in rows):
        cols.append(("status", "status"))
    lines = ["| " + " | ".join(h for _, h in cols) + " |",
             "| " + " | ".join("---" if k in ("name", "overrides", "status") else "---:" for k, _ in cols) + " |"]
    lines += ["| " + " | ".join(_cell(r.get(k)) for k, _ in cols) + " |" for r in rows]
    write_markdown(path, "Sweep", description, "\n".join(lines), argv=argv, prog=prog)
    write_csv(path.with_suffix(".csv"), [{k: r.get(k) for k, _ in cols} for r in rows])


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", help="config file or module, optionally :function (default get_config)")
    ap.add_argument("--data", required=True, nargs="+",
                    help="shard folder(s) (the config's data_dir; several are trained on together)")
    ap.add_argument("--workdir", required=True, help="folder of the runs: WORKDIR/<entry name>")
    ap.add_argument("--steps", type=int, default=300, help="training steps per entry (default 300)")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="run only these entries (in sweep() order)")
    ap.add_argument("--seed", type=int, help="seed of every entry (default: the config's)")
    ap.add_argument("--out", help="markdown table (default WORKDIR/sweep.md; a .csv beside it)")
    ap.add_argument("--val", nargs="+", metavar="NAME=DIR",
                    help="also score every entry on these shard folders, whole (e.g. held-out shapes at one "
                         "resolution); columns NAME.band_head_auroc, NAME.band_head_fpr_at_target, ...")
    ap.add_argument("--baseline", metavar="W.msgpack",
                    help="an exported prior scored as a first row (the starting point of fine-tune entries)")
    ap.add_argument("--verbose", action="store_true", help="show the trainer's progress lines")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    prog = None if argv is None else os.path.relpath(__file__)
    workdir = Path(args.workdir)
    out = Path(args.out) if args.out else workdir / "sweep.md"
    try:
        if args.steps <= 0:
            raise SweepError(f"--steps must be positive, not {args.steps}")
        if args.baseline and not (Path(args.baseline).is_file() and Path(args.baseline + ".json").is_file()):
            raise SweepError(f"--baseline {args.baseline}: expected an exported prior (.msgpack with its .json card)")
        for folder in args.data:
            if not sorted(Path(folder).glob("shard_*.npz")):
                raise SweepError(f"no shard_*.npz in --data {folder}")
        module, fn_name = load_config_module(args.config)
        data_dir = os.pathsep.join(os.path.abspath(d) for d in args.data)
        entries = build_entries(module, fn_name, data_dir=data_dir, steps=args.steps, seed=args.seed)
        if args.only:
            names = [e["name"] for e in entries]
            unknown = [n for n in args.only if n not in names]
            if unknown:
                raise SweepError(f"--only {unknown[0]!r} is no sweep() entry (entries: {', '.join(names)})")
            entries = [e for e in entries if e["name"] in args.only]
        val = parse_val(args.val)
        for e in entries:
            check_run_dir(e, workdir / e["name"])
    except (SweepError, cli.CLIError) as exc:
        print(f"sweep: error: {exc}", file=sys.stderr)
        return 2

    from prs_jax.runtime import enable_compilation_cache

    enable_compilation_cache()
    seeds = sorted({e["config"].seed for e in entries})
    rows, failed = [], 0
    if args.baseline:
        rows.append(baseline_row(args.baseline, entries[0]["config"], val))
        print(f"sweep: baseline {args.baseline} scored in {rows[0]['wall_s']:.1f} s", flush=True)
    for i, e in enumerate(entries, 1):
        run_dir = workdir / e["name"]
        t0 = time.perf_counter()
        row = cached_row(e, run_dir, val)
        if row is not None:
            what = f"skipped (done at step {row['step']}, {row['wall_s']:.1f} s then)"
        else:
            try:
                row = run_entry(e, run_dir, print_fn=print if args.verbose else (lambda *a, **k: None), val=val)
                what = f"done at step {row['step']} in {row['wall_s']:.1f} s"
            except Exception as exc:  # noqa: BLE001 - one line per failed entry; the others still run
                failed += 1
                msg = (str(exc).strip().splitlines() or [""])[0][:200]
                row = dict(name=e["name"], overrides=e["overrides"], wall_s=time.perf_counter() - t0,
                           status=f"failed: {type(exc).__name__}: {msg}")
                what = f"FAILED after {row['wall_s']:.1f} s: {type(exc).__name__}: {msg}"
        rows.append(row)
        print(f"sweep [{i}/{len(entries)}] {e['name']}: {what}, best val loss {_cell(row.get('best_val_loss'))}",
              flush=True)
        description = (
            f"Seed: `{', '.join(map(str, seeds))}`  \n"
            f"Config `{args.config}` with each `sweep()` entry applied, {args.steps} steps each, data "
            f"`{' '.join(args.data)}`, runs in `{workdir}`; {i}/{len(entries)} entries done"
            + (f" ({failed} failed)" if failed else "") + ".\n\n"
            "Train loss: the last logged training batch. Best val loss: the trainer's validation loss, "
            "best over its evaluations. The other measures (prs_jax.train.evaluate) are those of the "
            "best-validation params on the same validation split (eval_batches batches). Wall s: "
            "building, compiling, training and evaluating in the sweep run that finished the entry; "
            "train s: the trainer's step time over all its resumes."
            + (f" The first row is the exported prior `{args.baseline}` (--baseline) on the same split and "
               "folders, with its head's own distances, as the entries' are." if args.baseline else ""))
        write_table(out, rows, description=description, argv=argv, prog=prog)
    print(f"sweep: wrote {out}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
