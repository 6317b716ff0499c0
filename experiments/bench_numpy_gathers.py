"""numpy's ways of gathering rows, timed against each other: what ``prs_jax.mesh.host.rows_at``,
``rows_where`` and ``sorted_contains`` are built on.

    .venv/bin/python experiments/bench_numpy_gathers.py --out experiments/results/bench_numpy_gathers.md

Every pair computes the same array (the script checks it); the table gives the median time of
each over ``--repeats`` runs of ``--number`` calls and their ratio. The host stages (the
collapse, the refinement, the patch covering, the guard) gather rows of vertex and face arrays
millions of times a call, so the faster form is what they use.
"""

from __future__ import annotations

import argparse
import timeit

import numpy as np

from prs_jax.results import write_markdown


def _cases(n: int, rng):
    """(what, fancy form, faster form) at ``n`` indices / rows."""
    faces = rng.integers(0, max(n // 2, 10), (n, 3))
    verts = rng.random((max(n // 2, 10), 3))
    flat = rng.random(n)
    index = rng.integers(0, n, n)
    vindex = rng.integers(0, len(verts), (n, 3))
    mask = rng.random(n) < 0.5
    keys = np.unique(rng.integers(0, 1 << 40, n))
    query = rng.choice(keys, 4 * n) + rng.integers(0, 2, 4 * n)

    def random_search():
        return np.take(keys, np.minimum(np.searchsorted(keys, query), len(keys) - 1)) == query

    def sorted_search():
        order = np.argsort(query)
        out = np.empty(len(query), bool)
        q = np.take(query, order)
        out[order] = np.take(keys, np.minimum(np.searchsorted(keys, q), len(keys) - 1)) == q
        return out

    return [
        ("rows of i64[N, 3] by index", lambda: faces[index], lambda: np.take(faces, index, axis=0)),
        ("corners of f64[V, 3] by i64[N, 3]", lambda: verts[vindex], lambda: np.take(verts, vindex, axis=0)),
        ("f64[N] by index", lambda: flat[index], lambda: np.take(flat, index)),
        ("rows of i64[N, 3] by bool mask", lambda: faces[mask], lambda: np.compress(mask, faces, axis=0)),
        ("f64[N] by bool mask", lambda: flat[mask], lambda: np.compress(mask, flat)),
        ("4N keys in N sorted keys", random_search, sorted_search),
    ]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="experiments/results/bench_numpy_gathers.md")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    lines = ["| operation | N | fancy indexing (ms) | take / compress / sorted search (ms) | speed-up |",
             "| --- | ---: | ---: | ---: | ---: |"]
    for n in args.sizes:
        number = max(1, 200_000 // n)
        for what, fancy, fast in _cases(n, rng):
            assert np.array_equal(fancy(), fast()), what
            t = [np.median(timeit.repeat(fn, number=number, repeat=args.repeats)) / number * 1e3
                 for fn in (fancy, fast)]
            lines.append(f"| {what} | {n} | {t[0]:.3f} | {t[1]:.3f} | {t[0] / t[1]:.2f}x |")
            print(lines[-1], flush=True)
    print(write_markdown(args.out, "numpy gathers: fancy indexing against take, compress and sorted search",
                         f"numpy {np.__version__}, this machine's CPU, one thread; medians of {args.repeats} runs; "
                         "the same result in each pair (checked).", "\n".join(lines), argv=argv))


if __name__ == "__main__":
    main()
