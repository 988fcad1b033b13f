"""The report of a replayed recording (``landsite replay``): one self-contained HTML page.

The figures are the mission report's own (:func:`landsite.report.mission.mission_figures`: the prior
map, Pr(K > kappa) after each level close, the capture points over the prior map), drawn from the
replay's belief maps and the recording's frames.
"""

from __future__ import annotations

import html
import os
from pathlib import Path

import numpy as np

from landsite.files import atomic_path, staged_set, write_json_atomic, write_text_atomic
from landsite.report.mission import camera_footprint, figure_html, mission_figures
from landsite.sim.recording import summary


def replay_figures(result, recording) -> dict[str, bytes]:
    """PNG bytes of the replay's figures by name ("prior", "exceedance", "trajectory")."""
    frames = [{"x": ev["pose"]["x"], "y": ev["pose"]["y"], "altitude": ev.get("altitude", ev["pose"]["z"]),
               "level": ev.get("level") if ev.get("sensed", True) else None,
               "purpose": "level"}
              for ev in recording.events if "frame" in ev]
    record = {"outcome": "replay", "seed": recording.seed, "frames": frames, "trajectory": [],
              "reachability": {"kappa": recording.cfg.mission.kappa},
              "level_closes": [{"batch": n + 1, "level": c["level"], "altitude_m": c["altitude_m"],
                                "trials": c["trials"]} for n, c in enumerate(result.closes)]}
    arrays = {"prior_label": recording.prior.label, "level_maps": result.level_maps}
    return mission_figures(record, arrays, recording.prior.grid, footprint=camera_footprint(recording.cfg))


def write_replay_report(path: str | os.PathLike, result, recording) -> Path:
    """Write ``report.html`` of a replay (figures inlined as base64 PNG) to ``path``, atomically."""
    figs = replay_figures(result, recording)

    def img(name: str, caption: str) -> str:
        return figure_html(figs, name, caption)

    rows = "".join(f"<tr><td>{n + 1}</td><td>{c['level']}</td><td>{c['altitude_m']:g}</td><td>{c['frames']}"
                   f"</td><td>{c['trials']}</td><td>{c['successes']}</td></tr>"
                   for n, c in enumerate(result.closes))
    kappa = recording.cfg.mission.kappa
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>landsite replay</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em;max-width:1100px}}
table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px;font-size:13px}}
img{{max-width:100%}}figcaption{{color:#555;font-size:13px}}</style></head><body>
<h1>landsite replay of {html.escape(str(recording.path))}</h1>
<p>{result.frames} frames ({result.sensed} sensed), {len(result.closes)} level closes; recorded seed
{html.escape(str(recording.seed))}, recorded sensor {html.escape(str(recording.sensor))}.</p>
<table><tr><th>close</th><th>level</th><th>altitude (m)</th><th>frames</th><th>trials</th>
<th>successes</th></tr>{rows}</table>
{img('prior', "The operator's prior map at cell resolution.")}
{img('exceedance', f'Pr(K > {kappa:g}) of every cell after each level close, replayed.')}
{img('trajectory', 'Capture points of the recording over the prior map.')}
</body></html>
"""
    write_text_atomic(path, page)
    return Path(path)


#: The files of a replay, by name.
REPLAY_FILES = {"belief": "belief.npz", "level_maps": "level_maps.npz", "summary": "replay.json",
                "report": "report.html"}


def write_replay(result, recording, out: str | os.PathLike) -> dict[str, Path]:
    """Write a replay's belief maps into the folder ``out`` (created if needed; ``landsite replay``
    holds it, :func:`landsite.files.output_dir`), as one set replaced whole: ``belief.npz`` (the
    belief grid), ``level_maps.npz`` (``exceedance`` (n, rows, cols) after each close, with its
    ``levels``), ``replay.json`` (the numbers) and ``report.html`` (:func:`write_replay_report`).
    Returns name -> path."""
    names = REPLAY_FILES
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with staged_set(out, tuple(names.values())) as stage:
        result.belief.save(stage / names["belief"])
        with atomic_path(stage / names["level_maps"]) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, exceedance=result.level_maps,
                     levels=np.array([c["level"] for c in result.closes], dtype=np.int64))
        write_json_atomic(stage / names["summary"], summary(result, recording))
        write_replay_report(stage / names["report"], result, recording)
    return {k: out / v for k, v in names.items()}
