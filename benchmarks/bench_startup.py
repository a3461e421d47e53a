"""Start-up of `hilrt run` against importing numpy and scipy.signal, side by side.

Each repeat times, in alternation, ``python -c "import numpy, scipy.signal"`` and
``hilrt run --duration <one tick> --no-log --free-run --no-live --quiet`` (to its exit,
so the first tick and the teardown are both inside). Prints both medians and the ratio.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 5]
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time

IMPORTS = [sys.executable, "-c", "import numpy, scipy.signal"]
RUN = [
    sys.executable, "-m", "hilrt.tools.cli.main", "run", "--duration", "0.0002",
    "--no-log", "--free-run", "--no-live", "--quiet",
]  # fmt: skip


def _seconds(argv: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, capture_output=True, timeout=300)
    return time.perf_counter() - t0


def main(repeats: int = 5) -> None:
    _seconds(IMPORTS), _seconds(RUN)  # warm the file cache for both
    imports, runs = [], []
    for _ in range(repeats):
        imports.append(_seconds(IMPORTS))
        runs.append(_seconds(RUN))
    a, b = statistics.median(imports), statistics.median(runs)
    print(
        f"import numpy, scipy.signal: median {a:.3f} s  ({', '.join(f'{x:.2f}' for x in imports)})"
    )
    print(f"hilrt run, one tick:        median {b:.3f} s  ({', '.join(f'{x:.2f}' for x in runs)})")
    print(f"ratio run/import: {b / a:.2f} (goal: at most 1.5)")


if __name__ == "__main__":
    n = int(sys.argv[sys.argv.index("--repeats") + 1]) if "--repeats" in sys.argv else 5
    main(n)
