"""Capture to decision: every frame of real missions through the flight computer, stage by stage.

The missions of :data:`SEEDS` (default 1 km^2 cities, strategy ``ours``, the shipped BiSeNet; the
cities come from the cache, generated on first use) are flown by :class:`landsite.mission.run.Mission`
with each stage of the flight computer timed on every frame, as **CPU time of the calling thread**
(``time.thread_time``: the cost on one core, even on a machine busy with other work) with torch on
one thread, so that the network's whole cost is on the thread timed. The stages, in the order a
frame meets them (:data:`STAGES`):

* ``ground`` -- the ground the frame sees, estimated from its depth once per frame
  (:mod:`landsite.sensing.ground`; the heights and the sensed surface heights stand on it);
* ``heights`` -- the frame's depth and pose turned into heights above that ground (BiSeNet's height
  channel; timed on its own on the same frame, and taken out of ``segment``);
* ``segment`` -- the segmenter: input tensor, forward pass, softmax (heights taken out);
* ``counts`` -- back-projection and per-cell pixel counts (the pipeline's ``process`` less the
  segmenter and the ledger);
* ``trials`` -- the level ledger's best-view update (each cell's trial so far);
* ``obstacles`` -- the sensed surface heights raising the planner's obstacle map;
* ``belief`` -- on a batch's last frame: the level closed, its trials applied to the belief grid,
  Pr(K > kappa) and the outlook;
* ``plan`` -- the planner's next decision: the next capture of the batch, or on a batch's last frame
  the whole decision (candidates, costs, the next batch's coverage).

A frame's **capture to decision** is the sum of its stages: what the drone waits for between the
capture and the command that needs it. Reported per stage and in total, as the median over every
frame and over the frames of each purpose (survey, descend, confirm), each as a ratio to the **raw
forward pass** measured in the same run (the network alone on a prepared input tensor, BatchNorm
folded, one thread: best CPU time of 5). The target, 150 ms a frame on 2 cores, is compared with
the 2-core estimate: the segmenter's **wall** time at 2 threads (best of 5 on the mission frames,
which a loaded machine inflates) in place of its one-thread CPU time, the other stages as measured.
A new stage is one more entry of :data:`STAGES` and one more timer.

Run: ``python -m benchmarks pipeline``.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from benchmarks.bench_sensing import best_cpu_time
from benchmarks.harness import Results, best_time
from landsite.sensing.ground import frame_ground, frame_heights

SEEDS = (1000, 1001, 1002)
TARGET_S = 0.150
#: The flight computer's stages of one frame, in order (see the module docstring).
STAGES = ("ground", "heights", "segment", "counts", "trials", "obstacles", "belief", "plan")


def _thread_timed(fn, add, stage: str):
    """``fn`` with ``add(stage, seconds)`` called with its thread CPU time on every call."""

    def timed(*args, **kwargs):
        t0 = time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            add(stage, time.thread_time() - t0)

    return timed


class _Frames:
    """Per-frame stage times of one mission: the segmenter and the instruments of its pipeline and
    planner all add into the entry of the latest frame."""

    def __init__(self, segmenter) -> None:
        self.segmenter = segmenter
        self.entries: list[dict] = []
        self.frames: list = []
        self.current: dict = {}  # what runs before the first frame (the start) is left out

    def segment(self, frame):
        """The mission's segmenter: opens the frame's entry and times it."""
        self.current = {}
        self.entries.append(self.current)
        self.frames.append(frame)
        t0 = time.thread_time()
        frame_ground(frame)  # once per frame: kept on the frame for the heights and the counts
        t1 = time.thread_time()
        frame_heights(frame)
        t2 = time.thread_time()
        p = self.segmenter.segment(frame)
        t3 = time.thread_time()
        self.current.update(ground=t1 - t0, heights=t2 - t1, segment=(t3 - t2) - (t2 - t1))
        return p

    def add(self, stage: str, seconds: float) -> None:
        """Add ``seconds`` to ``stage`` of the latest frame."""
        self.current[stage] = self.current.get(stage, 0.0) + seconds

    def instrument(self, mission) -> None:
        """Time the pipeline's and the planner's per-frame calls of ``mission`` into the frames."""
        pipe, ledger, planner = mission.pipeline, mission.pipeline.ledger, mission.planner
        pipe.process = _thread_timed(pipe.process, self.add, "process")
        ledger.add_view = _thread_timed(ledger.add_view, self.add, "trials")
        pipe.close_level = _thread_timed(pipe.close_level, self.add, "belief")
        planner.obstacles.sense = _thread_timed(planner.obstacles.sense, self.add, "obstacles")
        planner.next_capture = _thread_timed(planner.next_capture, self.add, "plan")
        planner.batch_closed = _thread_timed(planner.batch_closed, self.add, "plan")

    def rows(self, purposes: list[str]) -> list[dict]:
        """One dict per frame: every stage's seconds, the total and the frame's purpose."""
        out = []
        for e, purpose in zip(self.entries, purposes, strict=True):
            stage = {s: e.get(s, 0.0) for s in STAGES}
            # process = the timed ground and heights + the segmenter (which computes the heights again)
            # + counts + trials
            stage["counts"] = (e["process"] - e["ground"] - 2 * e["heights"] - e["segment"]
                               - stage["trials"])
            out.append({**stage, "total": sum(stage.values()), "purpose": purpose})
        return out


def _fly(cfg, seed: int, segmenter) -> tuple[_Frames, dict]:
    from landsite.app.parts import make_simulator
    from landsite.mission.run import Mission

    sim = make_simulator("embedded", cfg, seed)
    frames = _Frames(segmenter)
    mission = Mission(cfg, sim, frames, seed=seed, sensor="bisenet", keep_thumbnails=False)
    frames.instrument(mission)
    record = mission.run()
    return frames, record


def _median_ms(values) -> float:
    return statistics.median(values) if values else float("nan")


def main(results: Results) -> None:
    import torch

    from landsite.app.parts import default_sensor
    from landsite.config import load_config, replace
    from landsite.segmentation.bisenet import network_input
    from landsite.segmentation.segmenter import BiSeNetSegmenter

    cfg = load_config()
    if default_sensor(cfg) != "bisenet":
        print("pipeline: skipped (no shipped BiSeNet weights)")
        return
    one = replace(cfg, segmentation={"threads": 1})
    seg = BiSeNetSegmenter(one.segmentation, device="cpu")
    rows, kept = [], []
    for seed in SEEDS:
        frames, record = _fly(one, seed, seg)
        purposes = [f["purpose"] for f in record["frames"]]
        rows += frames.rows(purposes)
        kept += frames.frames[:: max(1, len(frames.frames) // 3)]
        print(f"pipeline: seed {seed}: {record['outcome']}, {len(purposes)} frames "
              f"({', '.join(f'{purposes.count(p)} {p}' for p in ('survey', 'descend', 'confirm'))})")

    frame = kept[0]
    x = network_input(frame.rgb[None], frame_heights(frame)[None] if seg.reads_height else None)
    x = x.contiguous(memory_format=torch.channels_last)

    def forward() -> None:
        with torch.inference_mode():
            seg.model(x, mode="prob")

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    raw = best_cpu_time(forward, repeat=5)
    results.add("raw forward pass 640x480, 1 thread (thread CPU time)", raw)
    n = len(rows)
    for stage in STAGES:
        med = _median_ms([r[stage] for r in rows])
        mean = float(np.mean([r[stage] for r in rows]))
        results.add(f"  {stage}: median over {n} frames (CPU)", med, baseline="raw forward",
                    baseline_seconds=raw, note=f"mean {mean * 1e3:.1f} ms, max "
                                               f"{max(r[stage] for r in rows) * 1e3:.1f} ms")
    total = _median_ms([r["total"] for r in rows])
    results.add(f"capture to decision, median over {n} frames, 1 thread (CPU)", total,
                baseline="raw forward", baseline_seconds=raw,
                note=f"p90 {np.quantile([r['total'] for r in rows], 0.9) * 1e3:.0f} ms")
    for purpose in ("survey", "descend", "confirm"):
        mine = [r["total"] for r in rows if r["purpose"] == purpose]
        if mine:
            results.add(f"  {purpose} frames ({len(mine)}), median (CPU)", _median_ms(mine),
                        baseline="raw forward", baseline_seconds=raw,
                        note=f"max {max(mine) * 1e3:.0f} ms")

    seg2 = BiSeNetSegmenter(replace(cfg, segmentation={"threads": 2}).segmentation, device="cpu")
    wall2 = statistics.median(best_time(lambda f=f: seg2.segment(f), repeat=5) for f in kept)
    torch.set_num_threads(2)
    raw2 = best_time(forward, repeat=5)
    torch.set_num_threads(threads)
    results.add("segmenter (heights, network, softmax), 2 threads (wall, best of 5)", wall2,
                baseline="raw forward at 2 threads", baseline_seconds=raw2)
    rest = [r["total"] - r["heights"] - r["segment"] for r in rows]
    two = wall2 + _median_ms(rest)
    results.add("capture to decision on 2 cores (segmenter wall + the rest's CPU)", two, target=TARGET_S,
                baseline="raw forward at 2 threads", baseline_seconds=raw2,
                note=f"the rest: median {_median_ms(rest) * 1e3:.1f} ms, max {max(rest) * 1e3:.1f} ms")


if __name__ == "__main__":
    main(Results())
