"""experiments/sweep.py: a config's sweep() entries trained, tabulated, resumed and checked."""
import math
import time

import pytest

from experiments import sweep
from tests.support.synthetic import write_synthetic_shards

ONLY = ["task=distance", "task=direction"]


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("shards"))
    write_synthetic_shards(d, n_shards=2, patches_per_shard=16, n_shapes=4, seed=0)
    return d


def _table_rows(text):
    lines = [x for x in text.splitlines() if x.startswith("| ")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    return [dict(zip(head, (c.strip() for c in x.strip("|").split("|")))) for x in lines[2:]]


def test_sweep_runs_tabulates_and_skips_finished_entries(data_dir, tmp_path, capsys):
    runs = tmp_path / "runs"
    argv = ["experiments/configs/tiny.py", "--data", data_dir, "--workdir", str(runs), "--steps", "3",
            "--seed", "1", "--only", *ONLY]
    assert sweep.main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    progress = [x for x in out if x.startswith("sweep [")]
    assert len(progress) == 2 and progress[0].startswith("sweep [1/2] task=distance: done at step 3")
    text = (runs / "sweep.md").read_text()
    assert "Command: `python experiments/sweep.py experiments/configs/tiny.py" in text and "--only" in text
    assert "Commit: `" in text and "Commit: `unknown`" not in text and "Seed: `1`" in text
    rows = _table_rows(text)
    assert [r["name"] for r in rows] == ONLY and [r["overrides"] for r in rows] == ["task=distance", "task=direction"]
    for r in rows:
        assert r["steps"] == "3" and math.isfinite(float(r["train loss"])) and math.isfinite(float(r["best val loss"]))
    assert math.isfinite(float(rows[0]["distance_rmse"])) and math.isfinite(float(rows[1]["direction_recall"]))
    assert (runs / "sweep.csv").exists()
    # re-run: both entries are finished, nothing is built or trained, the table is the same
    t0 = time.perf_counter()
    assert sweep.main(argv) == 0
    assert time.perf_counter() - t0 < 5
    progress = [x for x in capsys.readouterr().out.splitlines() if x.startswith("sweep [")]
    assert len(progress) == 2 and all(": skipped (done at step 3" in x for x in progress)
    assert _table_rows((runs / "sweep.md").read_text()) == rows


@pytest.mark.parametrize("bad, key", [("learning_rat=1e-3", "'learning_rat'"), ("model=dict(depht=3)", "'depht'")])
def test_unknown_override_key_is_one_line_before_training(bad, key, data_dir, tmp_path, capsys):
    cfg = tmp_path / "cfg.py"
    cfg.write_text("from experiments.configs.tiny import get_config  # noqa: F401\n\n\n"
                   f"def sweep():\n    return [dict(name='ok'), dict(name='typo', {bad})]\n")
    runs = tmp_path / "runs"
    assert sweep.main([str(cfg), "--data", data_dir, "--workdir", str(runs), "--steps", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sweep: error: sweep() entry 2 ('typo'): ") and key in err[0]
    assert not runs.exists()


def test_val_folders_are_scored_per_entry_and_bad_ones_are_one_line(data_dir, tmp_path, capsys):
    runs = tmp_path / "runs"
    argv = ["experiments/configs/tiny.py", "--data", data_dir, "--workdir", str(runs), "--steps", "2",
            "--only", "task=distance", "--val", f"held={data_dir}"]
    assert sweep.main(argv) == 0
    rows = _table_rows((runs / "sweep.md").read_text())
    assert 0.0 <= float(rows[0]["held.distance_recall"]) <= 1.0
    assert math.isfinite(float(rows[0]["held.distance_fpr"]))
    assert "band_head_reliability" not in rows[0]        # lists stay in the row's JSON only
    # the same --val again reuses the row; another set of folders scores the finished entry again
    capsys.readouterr()
    assert sweep.main(argv) == 0
    assert ": skipped (done at step 2" in capsys.readouterr().out
    assert sweep.main(argv[:-2]) == 0
    out = capsys.readouterr().out
    assert "done at step 2" in out and "skipped" not in out
    assert "held.distance_recall" not in (runs / "sweep.md").read_text()
    for bad, msg in (("held", "expected NAME=DIR"), (f"a={tmp_path}", "no shard_*.npz in")):
        assert sweep.main(argv[:-1] + [bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err


def test_baseline_prior_is_the_first_row_with_the_entries_measures(data_dir, tmp_path, capsys):
    from experiments.configs import tiny
    from prs_jax.train.evaluate import export_weights
    from prs_jax.train.trainer import Trainer

    Trainer(tiny.get_config("distance", data_dir).replace(num_steps=2, eval_every=0), str(tmp_path / "w"),
            print_fn=lambda *a, **k: None).train()
    export_weights(str(tmp_path / "w"), str(tmp_path / "w.msgpack"))
    runs = tmp_path / "runs"
    argv = ["experiments/configs/tiny.py", "--data", data_dir, "--workdir", str(runs), "--steps", "2",
            "--only", "task=distance", "--val", f"held={data_dir}", "--baseline", str(tmp_path / "w.msgpack")]
    assert sweep.main(argv) == 0
    text = (runs / "sweep.md").read_text()
    rows = _table_rows(text)
    assert [r["name"] for r in rows] == ["baseline: w.msgpack", "task=distance"]
    for r in rows:
        assert math.isfinite(float(r["distance_rmse"])) and math.isfinite(float(r["held.distance_fpr"]))
    assert "1/1 entries done" in text and "(--baseline)" in text
    assert sweep.main(argv[:-1] + [str(tmp_path / "none.msgpack")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "expected an exported prior" in err[-1]
