"""The benchmark on one tiny shape: rows, failures recorded, summary; `prs eval` on itself."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from prs_jax import baselines
from prs_jax.bench import parse_gt_specs, run_bench
from prs_jax.cli import main
from prs_jax.mesh import save_mesh
from prs_jax.shapes.procedural import box_shape


def test_parse_gt_specs():
    assert parse_gt_specs(["test:2-4", "a.stl", "test:7"]) == [
        "test:2", "test:3", "test:4", "a.stl", "test:7"]
    with pytest.raises(ValueError):
        parse_gt_specs(["test:x"])
    with pytest.raises(ValueError):
        parse_gt_specs(["test:5-3"])
    assert parse_gt_specs(["val:0-1", "test:0"]) == ["val:0", "val:1", "test:0"]
    with pytest.raises(ValueError, match="val:A-B"):
        parse_gt_specs(["val:"])
    # shapes of one named family, the probes too
    assert parse_gt_specs(["val:knurl:0-1", "val:swept:2"]) == ["val:knurl:0", "val:knurl:1", "val:swept:2"]
    with pytest.raises(ValueError, match="unknown family 'teapot'"):
        parse_gt_specs(["val:teapot:0"])


def test_family_spec_builds_that_family():
    from prs_jax.bench import _load_gt

    shape, name = _load_gt("val:swept:1")
    assert name == "val_swept1" and shape.name.startswith("swept_")
    assert len(shape.feature_edges) > 0


def test_run_bench_rows_failures_summary(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("deliberate failure")

    monkeypatch.setitem(baselines.BASELINES, "Broken", broken)
    lines = []
    rows = run_bench(["test:0"], [24], ["MC33", "DC", "Broken"], tmp_path, n_samples=5000,
                     save_meshes=True, progress=lines.append)
    assert [r["method"] for r in rows] == ["MC33", "DC", "Broken"]
    assert len(lines) == 3
    ok = {r["method"]: r for r in rows if r["status"] == "ok"}
    assert set(ok) == {"MC33", "DC"}
    assert ok["MC33"]["watertight"] and ok["MC33"]["manifold"]
    assert 0 < ok["MC33"]["F_inf"] <= 100 and 0 < ok["DC"]["seconds"] < 600
    bad = rows[2]
    assert bad["status"] == "failed" and "deliberate failure" in bad["error"]

    with open(tmp_path / "results.csv") as fh:
        table = list(csv.DictReader(fh))
    assert [r["method"] for r in table] == ["MC33", "DC", "Broken"]
    assert table[2]["status"] == "failed" and "deliberate" in table[2]["error"]
    assert float(table[0]["seconds"]) == pytest.approx(ok["MC33"]["seconds"], rel=1e-6) and float(table[0]["FN_2l"]) > 0

    summary = (tmp_path / "summary.md").read_text()
    assert "commit:" in summary and "test0_" in summary and "## R = 24" in summary
    assert "| MC33 |" in summary and "| Broken |" in summary and "0/1" in summary
    assert "deliberate failure" in summary
    assert "**" in summary

    shape_dir = next((tmp_path / "meshes").iterdir())
    meta = json.loads((shape_dir / "meta.json").read_text())
    assert meta["voxel_size"] == pytest.approx(rows[0]["voxel_size"])
    assert {p.name for p in shape_dir.glob("*.ply")} >= {"gt.ply", "input_mc33.ply",
                                                         "MC33.ply", "DC.ply"}
    assert len(list((tmp_path / "figures").glob("*.png"))) == 1


def test_run_bench_resume_keeps_finished_rows(tmp_path, monkeypatch):
    """An interrupted bench goes on where it stopped: --resume keeps the rows of this commit and
    settings, reruns failed ones and those of another commit, and the summary covers them all."""
    calls = []
    real = baselines.BASELINES["MC33"]

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    def broken(*args, **kwargs):
        raise RuntimeError("deliberate failure")

    monkeypatch.setitem(baselines.BASELINES, "Counted", counted)
    monkeypatch.setitem(baselines.BASELINES, "Broken", broken)
    quiet = dict(n_samples=3000, figures=False, progress=lambda m: None)
    first = run_bench(["test:0"], [16, 20], ["Counted", "Broken"], tmp_path, **quiet)
    assert len(calls) == 2 and [r["status"] for r in first] == ["ok", "failed", "ok", "failed"]
    lines = []
    again = run_bench(["test:0"], [16, 20], ["Counted", "Broken"], tmp_path, resume=True,
                      n_samples=3000, figures=False, progress=lines.append)
    assert len(calls) == 2                       # both Counted rows kept, not recomputed
    assert "keeps 2 of the 4 rows" in lines[0]
    kept = [r for r in again if r["method"] == "Counted"]
    assert [r["FN_2l"] for r in kept] == pytest.approx([r["FN_2l"] for r in first if r["method"] == "Counted"])
    assert {r["method"] for r in again if r["status"] == "failed"} == {"Broken"}   # failed rows ran again
    summary = (tmp_path / "summary.md").read_text()
    assert "| Counted |" in summary and "## R = 20" in summary
    # other settings (here the samples) are not resumed
    run_bench(["test:0"], [16], ["Counted"], tmp_path, resume=True, n_samples=2000, figures=False,
              progress=lambda m: None)
    assert len(calls) == 3
    # a damaged results.csv keeps nothing and breaks nothing: every row runs again
    (tmp_path / "results.csv").write_text("spec,resolution,status\ntest:0,sixteen,ok\n\x00garbage")
    lines = []
    run_bench(["test:0"], [16], ["Counted"], tmp_path, resume=True, n_samples=2000, figures=False,
              progress=lines.append)
    assert len(calls) == 4 and "keeps 0 of the" in lines[0]


def test_run_bench_bad_shape_recorded(tmp_path):
    rows = run_bench([str(tmp_path / "missing.stl")], [16], ["MC33"], tmp_path,
                     n_samples=1000, figures=False, progress=lambda m: None)
    assert len(rows) == 1 and rows[0]["status"] == "failed"
    assert "does not exist" in rows[0]["error"]


def test_prs_eval_self_is_perfect(tmp_path, capsys):
    s = box_shape((1.0, 0.7, 0.5))
    path = tmp_path / "box.ply"
    save_mesh(path, s.verts, s.faces)
    out = tmp_path / "m.json"
    code = main(["eval", "--gt", str(path), "--rec", str(path), "--voxel-size", "0.05",
                 "--samples", "5000", "--json", str(out)])
    assert code == 0
    res = json.loads(out.read_text())
    for k in ("F_inf", "F_2l", "FN_inf", "FN_2l"):
        assert res[k] == pytest.approx(100.0)
    assert json.loads(capsys.readouterr().out)["F_inf"] == pytest.approx(100.0)


def test_prs_eval_refuses_a_mismatched_gt_and_warns_on_inside_out(tmp_path, capsys):
    """A reconstruction in another frame scores about 0 silently; prs eval refuses it in one
    line (exit 2) and warns when the reconstruction is inside out."""
    s = box_shape((1.0, 0.7, 0.5))
    gt = tmp_path / "box.ply"
    save_mesh(gt, s.verts, s.faces)
    far = tmp_path / "far.ply"
    save_mesh(far, s.verts + np.array([5.0, 0, 0]), s.faces)       # disjoint boxes
    shifted = tmp_path / "shifted.ply"
    save_mesh(shifted, s.verts + np.array([0.4, 0, 0]), s.faces)   # overlapping boxes, 8λ off
    for rec, words in ((far, "does not overlap"), (shifted, "lies")):
        code = main(["eval", "--gt", str(gt), "--rec", str(rec), "--voxel-size", "0.05", "--samples", "2000"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and words in err and len(err.splitlines()) == 1, err
    flipped = tmp_path / "flipped.ply"
    save_mesh(flipped, s.verts, np.asarray(s.faces)[:, ::-1])
    code = main(["eval", "--gt", str(gt), "--rec", str(flipped), "--voxel-size", "0.05", "--samples", "2000"])
    captured = capsys.readouterr()
    assert code == 0 and "inside out" in captured.err
    assert "λ" in json.loads(captured.out)["units"]


def test_prs_bench_cli_rejects_unknown_method(tmp_path, capsys):
    code = main(["bench", "--gt", "test:0", "--resolution", "16", "--methods", "Nope",
                 "--out", str(tmp_path / "o")])
    assert code == 2 and "unknown method" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_prs_bench_priors_folder(tmp_path, capsys, monkeypatch):
    # a missing folder is a one-line error before any work; a given folder reaches the provider
    code = main(["bench", "--gt", "test:0", "--resolution", "16", "--methods", "PRS",
                 "--priors", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "--priors" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
    (tmp_path / "empty").mkdir()                  # a folder without weights: also up front
    code = main(["bench", "--gt", "test:0", "--resolution", "16", "--methods", "PRS",
                 "--priors", str(tmp_path / "empty"), "--out", str(tmp_path / "o")])
    assert code == 2 and "fields.msgpack" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    import prs_jax.priors as priors_mod

    seen = []

    def fake_load(folder=None, **kw):
        seen.append(folder)
        raise priors_mod.PriorsError("stop here")

    monkeypatch.setattr(priors_mod, "load_priors_dir", fake_load)
    (tmp_path / "w").mkdir()
    rows = run_bench(["test:0"], [16], ["PRS"], str(tmp_path / "o2"), n_samples=2000,
                           figures=False, progress=lambda m: None, priors=str(tmp_path / "w"))
    assert seen == [str(tmp_path / "w")] and rows[0]["status"] != "ok"


def test_latest_rows_keeps_the_later_run():
    from prs_jax.bench import latest_rows

    rows = [dict(shape="a", resolution=64, method="PRS", v=1),
            dict(shape="a", resolution="64", method="MC33", v=2),
            dict(shape="a", resolution="64", method="PRS", v=3),   # a later run, CSV-typed
            dict(shape="a", resolution=96, method="PRS", v=4)]
    assert [r["v"] for r in latest_rows(rows)] == [2, 3, 4]


def test_run_records_of_merged_folders_list_each_original_run_once(tmp_path):
    """Merging a merged folder lists the runs behind it, not its own nested command."""
    from prs_jax.bench import run_records, summarize, write_runs

    for name, commit in (("a", "c1"), ("b", "c2"), ("c", "c3")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.md").write_text(
            summarize([], command=f"prs bench --out {name}", commit=commit))
    merged = tmp_path / "m"
    write_runs(merged / "runs.md", run_records(tmp_path / "a") + run_records(tmp_path / "b"))
    rows = write_runs(tmp_path / "runs.md", run_records(merged) + run_records(tmp_path / "b")
                      + run_records(tmp_path / "c"))
    assert [(Path(f).name, c, k) for f, c, k in rows] == [
        ("a", "prs bench --out a", "c1"), ("b", "prs bench --out b", "c2"), ("c", "prs bench --out c", "c3")]
