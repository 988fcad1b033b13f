"""Run every benchmark module (``python -m benchmarks [topic ...]``)."""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

from benchmarks.harness import Results


def main(argv: list[str]) -> int:
    here = Path(__file__).parent
    names = sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name.startswith("bench_"))
    if argv:
        names = [n for n in names if n.removeprefix("bench_") in argv]
    results = Results()
    for name in names:
        print(f"\n== {name.removeprefix('bench_')} ==", flush=True)
        importlib.import_module(f"benchmarks.{name}").main(results)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
