"""The model card of a BiSeNet weights file, written from its sidecar (``model_card.md`` beside it).

:func:`model_card` turns a sidecar (the architecture, the training record, the test-split figures,
the depth-robustness table, the figures before a fine-tuning and the suite's check set) into
Markdown; :func:`describe_weights` is the one paragraph ``landsite train-segmenter`` prints. The
tables' rows and columns are named here, and :mod:`landsite.segmentation.train` fills them.
"""

from __future__ import annotations

from pathlib import Path

from landsite.segmentation.metrics import QUALITY_TARGETS, format_scores
from landsite.segmentation.segmenter import read_sidecar

#: The headline figures of the model card (and of its robustness and check-set tables).
HEADLINE = tuple(QUALITY_TARGETS)
#: The small-hazard figures the model card adds to its robustness table.
SMALL_HAZARDS = ("furniture_recall", "person_recall")
#: The columns of the robustness table: the headline figures, then the small hazards not among them.
ROBUSTNESS = HEADLINE + tuple(k for k in SMALL_HAZARDS if k not in HEADLINE)
#: The robustness table's row of exact heights, and the name of its rows with the ground from the depth.
EXACT_ROW, DEPTH_GROUND = "exact heights (true pose and ground)", "ground from the depth"
#: The figures the model card compares with those of the weights a fine-tuning started from.
COMPARED = ("miou", "landable_accuracy", "furniture_recall", "person_recall")


def model_card(sidecar: dict) -> str:
    """The model card (Markdown) of a weights sidecar: architecture, training, figures, band table."""
    t = sidecar.get("training", {})
    arch = sidecar.get("arch", {})
    lines = ["# BiSeNet segmenter — model card", "",
             f"* Architecture: BiSeNet (Yu et al. 2018), width {arch.get('width')}, "
             + (f"1/4-resolution detail head of {arch['detail']} channels, " if arch.get("detail") else "")
             + (_height_channel(t) if arch.get("height") else "")
             + f"{sidecar.get('parameters')} parameters, {sidecar.get('bytes', 0) / 2**20:.2f} MiB; "
             f"softmax temperature {sidecar.get('temperature', float('nan')):.3f} (fitted on validation).",
             f"* Weights: `{sidecar.get('file')}`, SHA-256 `{sidecar.get('sha256')}`.",
             f"* Training: {t.get('steps')} steps of {t.get('batch_size')} images, seed {t.get('seed')}, "
             f"{t.get('seconds', 0) / 60:.1f} min on {t.get('device')} ({t.get('threads')} threads, "
             f"{t.get('images_per_second', 0):.1f} images/s).",
             *lineage(t.get("init")),
             f"* Test cities (unseen in training): {sidecar.get('test_city_seeds')}.", "",
             "## Figures on the test split", ""]
    lines.append(format_scores(sidecar["metrics"]))
    robust = sidecar.get("robustness")
    if robust:
        cols = ROBUSTNESS
        exact = robust.get(EXACT_ROW, {})
        spread = max((abs(fig[k] - exact[k]) for name, fig in robust.items() if name.endswith(DEPTH_GROUND)
                      and "noise" not in name for k in cols if fig.get(k) is not None
                      and exact.get(k) is not None), default=float("nan"))
        lines += ["## Depth robustness", "",
                  "The simulator's depth is exact. The figures above are measured with heights as flown: "
                  "each test image's depth back-projected with the configured navigation error (vertical "
                  "and attitude, seeded) and measured from the ground the depth shows "
                  "(landsite.sensing.ground). The same images with other heights (seeded); "
                  "\"navigation's ground\" is what a frame that sees no ground falls back to, and "
                  "person recall is below 40 m like street furniture's. A vertical bias moves the points "
                  "and the ground estimated from them alike, and the estimated plane takes up most of "
                  f"an attitude error's tilt, so the bias and attitude rows with the ground from the depth "
                  f"differ from the exact heights by at most {spread:.1e}:", "",
                  "| heights | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|",
                  "| as flown | " + " | ".join(_fmt(sidecar["metrics"].get(k)) for k in cols) + " |"]
        lines += [f"| {name} | " + " | ".join(_fmt(fig.get(k)) for k in cols) + " |"
                  for name, fig in robust.items()]
    before = sidecar.get("init_scores")
    if before and robust:
        after = {"as flown": sidecar["metrics"], **robust}
        lines += ["", "## Against the weights it was fine-tuned from", "",
                  f"The same test images and heights, scored with `{t.get('init', {}).get('file')}` "
                  "(before) and these weights (after):", "",
                  "| heights | " + " | ".join(f"{k} before / after" for k in COMPARED) + " |",
                  "|---" * (len(COMPARED) + 1) + "|"]
        lines += [f"| {name} | " + " | ".join(f"{_fmt(before[name].get(k))} / {_fmt(after[name].get(k))}"
                                              for k in COMPARED) + " |"
                  for name in before if name in after]
    check = sidecar.get("check")
    if check:
        m = check["metrics"]
        lines += ["", "## Suite check set", "",
                  f"The test suite re-renders a fixed check set ({check['frames_per_city']} views of each "
                  f"of test cities {check['city_seeds']}, altitudes stratified over the headline range, "
                  f"seed {check['seed']}) and requires at least 0.9 x these figures (ECE: at most the "
                  "figure / 0.9, or the target). They were measured on the same set when the weights were "
                  "made; the set is small, so they scatter around the test-split figures above.", "",
                  "| figure | check set |", "|---|---|"]
        lines += [f"| {k} | {m[k]:.4f} |" for k in HEADLINE if m.get(k) is not None]
    return "\n".join(lines) + "\n"


def _height_channel(training: dict) -> str:
    """The model card's words for the height channel and how it was trained."""
    seg, nav = training.get("segmentation", {}), training.get("navigation")
    words = ("a fourth input channel of height above the ground (from the frame's depth and pose, the "
             "ground estimated from the depth; trained with depth noise of sd "
             f"{seg.get('height_noise', 0) * 100:g}% of the range")
    if nav and "navigation_error_scale" in seg:
        words += (f", navigation errors of up to {seg['navigation_error_scale']:g} x the configured "
                  f"(vertical {nav.get('gnss_sigma_vertical'):g} m, attitude "
                  f"{nav.get('attitude_sigma_deg'):g} deg) and the navigation's ground for "
                  f"{seg.get('ground_fallback_share', 0) * 100:g}% of the images")
    return words + "), "


def _fmt(v) -> str:
    return "—" if v is None else f"{v:.3f}"


def lineage(init: dict | None) -> list[str]:
    """Model-card lines for the weights a fine-tuning started from, oldest last."""
    lines = []
    while init:
        lines.append(f"* Fine-tuned from `{init.get('file')}` (SHA-256 `{init.get('sha256')}`): "
                     f"{init.get('steps')} steps, {(init.get('seconds') or 0) / 60:.1f} min"
                     + (f"; {init['grafted']}." if init.get("grafted") else "."))
        init = init.get("init")
    return lines


def describe_weights(weights: str | Path) -> str:
    """One paragraph about a weights file: architecture, checksum and headline figures."""
    info = read_sidecar(weights)
    m = info.get("metrics", {})
    figs = ", ".join(f"{k} {m[k]:.3f}" for k in HEADLINE if m.get(k) is not None)
    return (f"{weights}: BiSeNet width {info['arch'].get('width')}, {info.get('parameters')} parameters, "
            f"sha256 {info['sha256'][:16]}...; {figs}")
