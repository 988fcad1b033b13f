"""The main job, ``landsite fly``, on the default 1 km^2 city: wall time in total and per stage.

Each run is :func:`landsite.experiments.fly_mission` (what ``landsite fly`` calls) in a fresh
interpreter (``multiprocessing`` spawn) with its own city cache (``$LANDSITE_CACHE``): **cold**
generates and caches the city, **warm** loads it. The oracle is timed cold and warm, and so is
BiSeNet when its shipped weights exist (its cold run starts from an empty cache of its own). Per
stage (render, segment, trials, belief, plan, flight, io) the seconds come from the record; each
stage is also given as a share of its run's wall time, and each total against the warm oracle run
measured here. The wall time includes the interpreter's start and imports, as a user's run does.
Targets (warm): under 30 s with the oracle, under 5 minutes with BiSeNet.

Run: ``python -m benchmarks fly``.
"""

from __future__ import annotations

import multiprocessing
import os
import tempfile
import time
from pathlib import Path

from benchmarks.harness import Results

SEED = 1
TARGETS = {"oracle": 30.0, "bisenet": 300.0}


def _child(out: str, cache: str, sensor: str, queue) -> None:
    os.environ["LANDSITE_CACHE"] = cache
    from landsite.app import fly_mission
    from landsite.config import load_config

    queue.put(fly_mission(load_config(), SEED, sensor=sensor, out=out))


def _fly(out: Path, cache: Path, sensor: str) -> tuple[float, dict]:
    ctx = multiprocessing.get_context("spawn")
    queue = ctx.Queue()
    t0 = time.perf_counter()
    proc = ctx.Process(target=_child, args=(str(out), str(cache), sensor, queue))
    proc.start()
    record = queue.get()
    proc.join()
    wall = time.perf_counter() - t0
    if proc.exitcode != 0:
        raise RuntimeError(f"fly_mission --sensor {sensor} failed with exit code {proc.exitcode}")
    return wall, record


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
    from landsite.app.parts import default_sensor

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
