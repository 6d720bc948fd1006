"""Recorded seven-mode DVMPC2 searches, replayed against a build of the search (not a test).

    python bench/replay_dvmpc7.py record DIR            # the multistep runs at 2.14 / 3.36 / 0.95 kg
    python bench/replay_dvmpc7.py build DIR/new.so      # the search of this checkout, compiled as searcher() does
    python bench/replay_dvmpc7.py run DIR LIB [--repeats 5] [--out DIR/x.txt]
    python bench/replay_dvmpc7.py count DIR LIB [--out DIR/x.cnt]     # instructions per search (valgrind)
    python bench/replay_dvmpc7.py same DIR/a.txt DIR/b.txt [--dir DIR]
    python bench/replay_dvmpc7.py subset DIR SUB DIR/a.txt [--worst 30] [--every 100]

``record`` runs the closed loop of bench/bench_dvmpc7.py (DVMPC2, seven modes, the paper's size) at
each mass and writes every ``dv_solve`` problem, with the exact bytes the controller passes, to
DIR/problems.bin (and DIR/problems.json: the mass of each).  ``run`` calls ``dv_solve`` of LIB on
each problem from a small C driver (no Python in the loop) and writes one line per search: the
answer, the cost and the feasibility as bit patterns, the predicted blocks, and the least CPU time
of ``--repeats`` solves [µs].  ``same`` says whether two such files agree on every answer, cost and
block count (bit for bit) and prints both files' times and blocks per mass.  ``count`` runs the
driver under callgrind, one dump per search, and reports the instructions per search (machine- and
load-independent).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

MASSES = (2.14, 3.36, 0.95)

DRIVER = r"""
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#ifdef COUNT
#include <valgrind/callgrind.h>
#endif
typedef int (*solve_t)(const long long *, const double *, const double *, const double *, const long long *,
                       const double *, long long *, double *);
static double now(void) { struct timespec t; clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t); return t.tv_sec + 1e-9 * t.tv_nsec; }
int main(int argc, char **argv) {
    void *h = dlopen(argv[1], RTLD_NOW);
    if (!h) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    solve_t f = (solve_t)dlsym(h, "dv_solve");
    FILE *in = fopen(argv[2], "rb");
    int repeats = atoi(argv[3]);
    long long n, k, hdr[4];
    if (fread(&n, 8, 1, in) != 1) return 2;
    for (k = 0; k < n; ++k) {
        long long ints[15], hist[4096], seq[10], seq0[10];
        double reals[8], p[64], x0[4], yref[4096], out[5], best = 1e30;
        int r;
        if (fread(hdr, 8, 4, in) != 4) return 2; /* n_p, n_hist, n_yref, n_moves */
        if (fread(ints, 8, 15, in) != 15 || fread(reals, 8, 8, in) != 8 || fread(p, 8, hdr[0], in) != (size_t)hdr[0] ||
            fread(x0, 8, 4, in) != 4 || fread(hist, 8, hdr[1], in) != (size_t)hdr[1] ||
            fread(yref, 8, hdr[2], in) != (size_t)hdr[2] || fread(seq0, 8, hdr[3], in) != (size_t)hdr[3])
            return 2;
        for (r = 0; r < repeats; ++r) {
            double t0, t1;
            memcpy(seq, seq0, sizeof seq0);
#ifdef COUNT
            CALLGRIND_ZERO_STATS;
#endif
            t0 = now();
            if (f(ints, reals, p, x0, hist, yref, seq, out) != 0) return 3;
            t1 = now();
#ifdef COUNT
            CALLGRIND_DUMP_STATS;
#endif
            if (t1 - t0 < best) best = t1 - t0;
        }
        {
            unsigned long long cb, fb;
            int m;
            memcpy(&cb, &out[0], 8);
            memcpy(&fb, &out[1], 8);
            for (m = 0; m < hdr[3]; ++m) printf("%lld", seq[m]);
            printf(" %016llx %016llx %.0f %.0f %.0f %.2f\n", cb, fb, out[2], out[3], out[4], best * 1e6);
        }
    }
    return 0;
}
"""


def _driver(count=False):
    from pneumaopt.native import compiler
    cc = compiler()
    exe = Path(tempfile.gettempdir()) / f"dvmpc7_replay{'_count' if count else ''}"
    src = exe.with_suffix(".c")
    src.write_text(DRIVER)
    subprocess.run([cc, "-O2", *(["-DCOUNT"] if count else []), str(src), "-o", str(exe), "-ldl"], check=True)
    return exe


def record(folder: Path):
    from bench_dvmpc7 import closed_loop
    from pneumaopt.controllers.dvmpc2 import DVMPC2Settings
    from pneumaopt.controllers.predictor import CompiledSearch, searcher
    from pneumaopt.params import load_plant
    P = load_plant("qi2019").to_vector()
    fast = searcher("qi2019")
    if not isinstance(fast, CompiledSearch):
        sys.exit("no compiled search here")
    folder.mkdir(parents=True, exist_ok=True)
    recs, masses = [], []
    for mass in MASSES:
        row, problems = closed_loop(mass, DVMPC2Settings(modes=7))
        print(f"{mass} kg: {len(problems)} searches, blocks median {row['nodes_median']:.0f} p99 {row['nodes_p99']:.0f} "
              f"max {row['nodes_max']}", flush=True)
        for pr in problems:
            fast.solve(pr, P)  # fills the buffers with the bytes the controller passes
            nm, nh, np_ = pr.n_moves, len(pr.hist), pr.n_moves * pr.n_delta
            recs.append(struct.pack("=4q", len(P), nh, np_, nm) + fast._ints.tobytes() + fast._reals.tobytes()
                        + np.asarray(P, dtype=float).tobytes() + fast._x0.tobytes() + fast._hist[:nh].tobytes()
                        + fast._yref[:np_].tobytes()
                        + np.asarray(pr.hint if pr.hint is not None else [0] * nm, dtype=np.int64).tobytes())
            masses.append(mass)
    with open(folder / "problems.bin", "wb") as fh:
        fh.write(struct.pack("=q", len(recs)))
        fh.writelines(recs)
    (folder / "problems.json").write_text(json.dumps({"masses": masses}))
    print(f"written {folder / 'problems.bin'} ({len(recs)} searches)")


def _records(folder: Path):
    """The raw records of DIR/problems.bin."""
    data = (folder / "problems.bin").read_bytes()
    (n,), off, recs = struct.unpack_from("=q", data), 8, []
    for _ in range(n):
        n_p, nh, np_, nm = struct.unpack_from("=4q", data, off)
        size = 8 * (4 + 15 + 8 + n_p + 4 + nh + np_ + nm)
        recs.append(data[off:off + size])
        off += size
    return recs


def subset(folder: Path, out: Path, results: Path, worst: int, every: int):
    """The ``worst`` searches of each mass by blocks (from a ``run`` file) and every ``every``-th search."""
    recs, masses = _records(folder), json.loads((folder / "problems.json").read_text())["masses"]
    nodes = np.array([float(ln.split()[3]) for ln in results.read_text().splitlines()])
    m = np.array(masses)
    pick = set(range(0, len(recs), every))
    for mass in MASSES:
        idx = np.flatnonzero(m == mass)
        pick |= set(idx[np.argsort(nodes[idx], kind="stable")[-worst:]].tolist())
    pick = sorted(pick)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "problems.bin", "wb") as fh:
        fh.write(struct.pack("=q", len(pick)))
        fh.writelines(recs[i] for i in pick)
    (out / "problems.json").write_text(json.dumps({"masses": [masses[i] for i in pick], "index": pick}))
    print(f"written {out / 'problems.bin'} ({len(pick)} searches)")


def build(out: Path):
    from pneumaopt.controllers.predictor import searcher
    s = searcher("qi2019")
    shutil.copy(s._lib._name, out)
    print(f"{s._lib._name} -> {out}")


def _summary(lines, masses):
    rows = [ln.split() for ln in lines]
    nodes = np.array([float(r[3]) for r in rows])
    us = np.array([float(r[6]) for r in rows])
    m = np.array(masses)
    for mass in MASSES:
        sel = m == mass
        n, u = nodes[sel], us[sel]
        print(f"  {mass} kg: blocks median {np.median(n):.0f} p99 {np.percentile(n, 99):.0f} max {n.max():.0f}; "
              f"CPU us median {np.median(u):.1f} p99 {np.percentile(u, 99):.1f} max {u.max():.1f} (> 1 ms: "
              f"{int(np.sum(u > 1000))}, > 600 us: {int(np.sum(u > 600))})")


def run(folder: Path, lib: Path, repeats: int, out: Path | None):
    exe = _driver()
    proc = subprocess.run([str(exe), str(lib.resolve()), str(folder / "problems.bin"), str(repeats)],
                          capture_output=True, text=True, check=True)
    if out:
        out.write_text(proc.stdout)
    _summary(proc.stdout.splitlines(), json.loads((folder / "problems.json").read_text())["masses"])


def count(folder: Path, lib: Path, out: Path | None):
    exe = _driver(count=True)
    with tempfile.TemporaryDirectory() as tmp:
        cg = Path(tmp) / "cg.out"
        subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=yes", "--combine-dumps=yes",
                        f"--callgrind-out-file={cg}", str(exe), str(lib.resolve()), str(folder / "problems.bin"), "1"],
                       capture_output=True, text=True, check=True)
        totals = [int(ln.split()[1]) for ln in cg.read_text().splitlines() if ln.startswith("summary:")]
    masses = json.loads((folder / "problems.json").read_text())["masses"]
    totals = totals[:len(masses)]  # the last dump: the program's exit
    if len(totals) != len(masses):
        sys.exit(f"{len(totals)} dumps for {len(masses)} searches")
    if out:
        out.write_text("\n".join(map(str, totals)) + "\n")
    t, m = np.array(totals, dtype=float), np.array(masses)
    print(f"  all: median {np.median(t) / 1e3:.0f} k, p99 {np.percentile(t, 99) / 1e6:.2f} M, max {t.max() / 1e6:.2f} M")
    for mass in MASSES:
        s = t[m == mass]
        print(f"  {mass} kg: instructions per search median {np.median(s) / 1e3:.0f} k, p99 "
              f"{np.percentile(s, 99) / 1e6:.2f} M, max {s.max() / 1e6:.2f} M")


def same(a: Path, b: Path, folder: Path | None):
    la, lb = a.read_text().splitlines(), b.read_text().splitlines()
    key = lambda ln: ln.split()[:6]  # noqa: E731
    diff = [i for i, (x, y) in enumerate(zip(la, lb)) if key(x) != key(y)]
    ans = [i for i, (x, y) in enumerate(zip(la, lb)) if x.split()[:3] != y.split()[:3]]
    print(f"{len(la)} / {len(lb)} searches; answers, costs and feasibility differ in {len(ans)}, "
          f"anything but the time (blocks included) in {len(diff)}")
    for i in diff[:5]:
        print(f"  {i}: {la[i]} | {lb[i]}")
    if folder is not None:
        masses = json.loads((folder / "problems.json").read_text())["masses"]
        for name, lines in ((a, la), (b, lb)):
            print(name)
            _summary(lines, masses)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("dir", type=Path)
    b = sub.add_parser("build")
    b.add_argument("out", type=Path)
    u = sub.add_parser("run")
    u.add_argument("dir", type=Path)
    u.add_argument("lib", type=Path)
    u.add_argument("--repeats", type=int, default=5)
    u.add_argument("--out", type=Path)
    c = sub.add_parser("count")
    c.add_argument("dir", type=Path)
    c.add_argument("lib", type=Path)
    c.add_argument("--out", type=Path)
    q = sub.add_parser("subset")
    q.add_argument("dir", type=Path)
    q.add_argument("out", type=Path)
    q.add_argument("results", type=Path)
    q.add_argument("--worst", type=int, default=30)
    q.add_argument("--every", type=int, default=100)
    s = sub.add_parser("same")
    s.add_argument("a", type=Path)
    s.add_argument("b", type=Path)
    s.add_argument("--dir", type=Path)
    args = ap.parse_args()
    if args.cmd == "record":
        record(args.dir)
    elif args.cmd == "build":
        build(args.out)
    elif args.cmd == "run":
        run(args.dir, args.lib, args.repeats, args.out)
    elif args.cmd == "count":
        count(args.dir, args.lib, args.out)
    elif args.cmd == "subset":
        subset(args.dir, args.out, args.results, args.worst, args.every)
    else:
        same(args.a, args.b, args.dir)


if __name__ == "__main__":
    main()
