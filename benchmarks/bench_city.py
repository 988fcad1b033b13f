"""Procedural city (landsite.world.city): generating 1 km^2 at 0.25 m texels, and loading it cached.

* generation of the default city (1000 m, 4000 x 4000 texels), timed once in a fresh process that
  also reports its peak resident memory (target: under 60 s and 1 GB); the baseline is writing the
  same layers once (zeros, a constant and a random albedo) in that process;
* loading the cached city (``load_city`` from a warm cache, best of 5; target under 2 s) against
  reading the same bytes raw (``np.fromfile`` of one flat file), with the peak traced memory.

Run: ``python -m benchmarks city``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.harness import Results, best_time, peak_traced_mib

SEED = 1

_CHILD = r"""
import json, resource, time
import numpy as np
from landsite.config import load_config
from landsite.world.city import generate_city
n = 4000
t0 = time.perf_counter()
h = np.zeros((n, n), np.float32); lab = np.full((n, n), 3, np.uint8); pl = lab.copy()
alb = np.random.default_rng(0).integers(0, 256, (n, n, 3), dtype=np.uint8)
base = time.perf_counter() - t0
del h, lab, pl, alb
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
t0 = time.perf_counter()
city = generate_city(SEED, load_config())
gen = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps({"gen": gen, "base": base, "rss": rss, "rss_before": rss0, "shape": city.grid.shape,
                  "movers": len(city.transients), "objects": len(city.objects),
                  "changes": len(city.changes)}))
"""


def main(results: Results) -> None:
    out = subprocess.run([sys.executable, "-c", _CHILD.replace("SEED", str(SEED))], check=True,
                         capture_output=True, text=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    results.add("city: generate 1 km^2 at 0.25 m (4000 x 4000)", r["gen"], target=60.0,
                baseline="writing its layers once", baseline_seconds=r["base"], memory_mib=r["rss"],
                note=f"peak RSS of the process (imports and baseline: {r['rss_before']:.0f} MiB); "
                     f"{r['movers']} movers, {r['objects']} objects, {r['changes']} changes")

    from landsite.config import load_config
    from landsite.world.city import load_city

    cfg = load_config()
    with tempfile.TemporaryDirectory() as tmp:
        city = load_city(SEED, cfg, cache_dir=tmp)  # generates and writes the cache
        raw = Path(tmp) / "raw.bin"
        with open(raw, "wb") as fh:
            for arr in (city.height, city.label, city.albedo, city.prior_label):
                fh.write(arr.tobytes())
        del city
        size_mib = sum(p.stat().st_size for p in Path(tmp).glob("city-*.npz")) / 2**20
        t_raw = best_time(lambda: np.fromfile(raw, np.uint8), repeat=5)
        t_load = best_time(lambda: load_city(SEED, cfg, cache_dir=tmp), repeat=5)
        mem = peak_traced_mib(lambda: load_city(SEED, cfg, cache_dir=tmp))
        results.add("city: load the cached 1 km^2 city", t_load, target=2.0,
                    baseline="np.fromfile of the same layer bytes", baseline_seconds=t_raw,
                    memory_mib=mem, note=f"peak traced; cache file {size_mib:.0f} MiB (.npz, "
                                         "uncompressed)")
        city = load_city(SEED, cfg, cache_dir=tmp)

    from landsite.world.prior_map import operator_prior_map

    t_copy = best_time(lambda: (city.height.copy(), city.label.copy(), city.albedo.copy()), repeat=3)
    t_prior = best_time(lambda: operator_prior_map(city, cfg), repeat=3)
    results.add("city: operator prior map at 2 m cells", t_prior, baseline="copying the layers once",
                baseline_seconds=t_copy, memory_mib=peak_traced_mib(lambda: operator_prior_map(city, cfg)))
    movers = city.transients
    clock = iter(np.arange(1.0, 1000.0, 0.2))
    t_adv = best_time(lambda: movers.advance(city, float(next(clock))), repeat=7)
    results.add(f"city: move {len(movers)} transients (advance 0.2 s)", t_adv,
                baseline="copying the layers once", baseline_seconds=t_copy,
                note="restore + re-stamp, dirty boxes returned")
