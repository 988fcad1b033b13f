"""The main job, ``landsite fly``, on the default 1 km^2 city: wall time in total and per stage.

Each run is a fresh process (``python -m landsite.cli fly --seed 1 --out DIR``) with its own city
cache (``$LANDSITE_CACHE``): **cold** generates and caches the city, **warm** loads it. The oracle is
timed cold and warm, and so is BiSeNet when its shipped weights exist (its cold run starts from an
empty cache of its own). Per stage (render, segment, trials, belief, plan, flight, io) the seconds
come from ``mission.json``; each stage is also given as a share of its run's wall time, and each
total against the warm oracle run measured here.
Targets (warm): under 30 s with the oracle, under 5 minutes with BiSeNet.

Run: ``python -m benchmarks fly``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness import Results

SEED = 1
TARGETS = {"oracle": 30.0, "bisenet": 300.0}


def _fly(out: Path, cache: Path, sensor: str) -> tuple[float, dict]:
    env = dict(os.environ, LANDSITE_CACHE=str(cache))
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "landsite.cli", "fly", "--seed", str(SEED), "--sensor", sensor,
           "--out", str(out)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"landsite fly --sensor {sensor} failed:\n{proc.stderr[-3000:]}")
    return wall, json.loads((out / "mission.json").read_text())


def _report(results: Results, name: str, wall: float, rec: dict, sensor: str, base: float | None,
            warm: bool) -> None:
    fl = rec["flight"]
    note = (f"{rec['outcome']}, site_safe {rec['site_safe']}, {fl['frames']} frames, "
            f"{fl['time_s']:.0f} s flown")
    results.add(f"fly {name}: total wall", wall, target=TARGETS[sensor] if warm else None,
                baseline="warm oracle" if base else None, baseline_seconds=base, note=note)
    for stage, secs in rec["compute_s"].items():
        if stage != "total":
            results.add(f"fly {name}: {stage}", secs, baseline="its run", baseline_seconds=wall)


def main(results: Results) -> None:
    from landsite.mission.run import default_sensor

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cache = tmp / "cache"
        cold, rec_cold = _fly(tmp / "oracle-cold", cache, "oracle")
        warm, rec_warm = _fly(tmp / "oracle-warm", cache, "oracle")
        _report(results, "oracle warm", warm, rec_warm, "oracle", None, True)
        _report(results, "oracle cold", cold, rec_cold, "oracle", warm, False)
        results.add("fly: city generation (cold - warm)", cold - warm, baseline="warm oracle",
                    baseline_seconds=warm)
        if default_sensor() == "bisenet":
            b_cache = tmp / "cache-bisenet"  # empty: the cold run generates the city again
            b_cold, rec_b_cold = _fly(tmp / "bisenet-cold", b_cache, "bisenet")
            b_warm, rec_b_warm = _fly(tmp / "bisenet-warm", b_cache, "bisenet")
            _report(results, "bisenet warm", b_warm, rec_b_warm, "bisenet", warm, True)
            _report(results, "bisenet cold", b_cold, rec_b_cold, "bisenet", warm, False)
            results.add("fly bisenet: city generation (cold - warm)", b_cold - b_warm,
                        baseline="warm bisenet", baseline_seconds=b_warm)
        else:
            print("fly bisenet: skipped (no shipped BiSeNet weights)")


if __name__ == "__main__":
    main(Results())
