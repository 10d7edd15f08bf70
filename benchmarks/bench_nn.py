"""Time forward+backward of the nn kernels at batch 16, widths 64/128/256, float32, one thread.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_nn.py [--json] [--batch 16] [--widths 64,128,256]
"""
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")              # before numpy is imported: one BLAS thread

import argparse  # noqa: E402
import json  # noqa: E402

from tracker_lite.nn.bench import bench_kernels  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--widths", default="64,128,256")
    args = ap.parse_args()
    widths = tuple(int(w) for w in args.widths.split(","))
    rows = bench_kernels(widths, args.batch, verbose=not args.json)
    if args.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
