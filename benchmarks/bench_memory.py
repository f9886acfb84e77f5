"""Memory over a long run: peak and current RSS every 100 steps of a 1000-step run,
with the full output (a VTU frame per step, the PVD and history CSV rewritten every
step, a checkpoint every 10 steps), for both models, each in a subprocess of its own.

* variational: a point source on the bundled open disc (meshes/disk.msh, 4770
  triangles), dt = 0.002 (t_end = 2);
* bcre: the same disc, nu = 0.05, lam = 0.005, a disc source, fixed dt = 0.001.

A run whose memory stays flat has the same peak RSS at step 1000 as at step 100 (the
history grows by a few numbers per step).  1 BLAS thread.

Usage::

    python benchmarks/bench_memory.py [--steps 1000] [--models variational,bcre]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

_REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _rss() -> tuple[float, float]:
    """(current, peak) resident set size in MiB, from /proc/self/status."""
    vals = {}
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(("VmRSS:", "VmHWM:")):
                key, kb = line.split()[:2]
                vals[key] = int(kb) / 1024.0
    return vals["VmRSS:"], vals["VmHWM:"]


def child(model_name: str, steps: int) -> None:
    sys.path.insert(0, _REPO)
    from threadpoolctl import threadpool_limits

    import femsand as fs

    threadpool_limits(1)
    dom = fs.Domain.from_file(os.path.join(_REPO, "meshes", "disk.msh"))
    if model_name == "variational":
        model = fs.VariationalModel(dom, k=1.0, source=fs.PointSource((0.0, 0.0), 1.0))
        dt = 0.002
    else:
        model = fs.BCREModel(dom, nu=0.05, lam=0.005, source=fs.DiskSource((0.0, 0.0), 0.05, 1.0))
        dt = 0.001
    marks, count = {}, [0]

    def every_step(t, *a):
        count[0] += 1
        if count[0] % 100 == 0:
            marks[count[0]] = _rss()

    out = tempfile.mkdtemp(prefix="femsand-memory-")
    tic = time.perf_counter()
    model.run(
        steps * dt,
        dt,
        output=os.path.join(out, "run"),
        checkpoint=os.path.join(out, "run.npz"),
        callback=every_step,
    )
    seconds = time.perf_counter() - tic
    print(json.dumps({"marks": marks, "seconds": seconds, "out": out}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--models", default="variational,bcre")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.steps)
        return
    print(f"{args.steps}-step runs with full output, 1 BLAS thread, RSS in MiB")
    print("| model | step | current RSS | peak RSS | peak / peak at step 100 |")
    print("|---|---:|---:|---:|---:|")
    for name in args.models.split(","):
        env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        proc = subprocess.run(
            [sys.executable, __file__, "--child", name, "--steps", str(args.steps)],
            capture_output=True,
            text=True,
            env=env,
        )
        if proc.returncode:
            print(f"| {name} | failed: {proc.stderr.strip().splitlines()[-1]} |||")
            continue
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        marks = {int(k): v for k, v in res["marks"].items()}
        base = marks[min(marks)][1]
        for step, (cur, peak) in sorted(marks.items()):
            print(f"| {name} | {step} | {cur:.1f} | {peak:.1f} | {peak / base:.3f} |")
        print(f"| {name} | ({res['seconds']:.0f} s, output in {res['out']}) ||||")
        subprocess.run(["rm", "-rf", res["out"]])


if __name__ == "__main__":
    main()
