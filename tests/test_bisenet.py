"""BiSeNet segmenter: architecture, training, weights files, data sets, scores (budget ~60 s).

Training runs use a tiny width on small synthetic images (coloured rectangles on a noisy road) and
one torch thread, so that they stay fast on a shared 2-core machine.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dataclasses import replace as respec  # noqa: E402

from landsite.config import SegmentationConfig, load_config, replace  # noqa: E402
from landsite.errors import ConfigError, FileFormatError, InputError  # noqa: E402
from landsite.grid import Grid  # noqa: E402
from landsite.labels import LANDABLE, NUM_CLASSES, label_id  # noqa: E402
from landsite.segmentation import dataset as ds  # noqa: E402
from landsite.segmentation.bisenet import BiSeNet, BiSeNetSpec, fuse_batchnorm  # noqa: E402
from landsite.segmentation.metrics import IGNORE, SegmentationScores, quality_failures  # noqa: E402
from landsite.segmentation.model_card import lineage, model_card  # noqa: E402
from landsite.segmentation.segmenter import (  # noqa: E402
    BiSeNetSegmenter,
    load_weights,
    read_sidecar,
    save_weights,
    sidecar_path,
)
from landsite.segmentation.train import (  # noqa: E402
    SegmentationLoss,
    class_weights,
    height_variants,
    learning_rate,
    train,
)
from landsite.sensing.ground import frame_heights  # noqa: E402
from landsite.sim import training  # noqa: E402
from landsite.world.city import City  # noqa: E402

TINY = BiSeNetSpec(width=0.25)


def segmenter_of(weights, **segmentation) -> BiSeNetSegmenter:
    """The BiSeNet segmenter of a weights file, with other segmentation settings."""
    return BiSeNetSegmenter(SegmentationConfig(weights=str(weights), **segmentation))

_COLOURS = {"road": (90, 90, 95), "building": (150, 80, 60), "grass": (60, 150, 60),
            "water": (20, 110, 170), "vehicle": (30, 60, 200), "street_furniture": (230, 220, 20)}
_HEIGHTS = {"building": 15.0, "vehicle": 1.5, "street_furniture": 2.5}


def synthetic_images(n: int, size: int = 48, seed: int = 0) -> ds.ImageSet:
    """Coloured rectangles (buildings, grass, water, vehicles, furniture) on a noisy road, with heights."""
    rng = np.random.default_rng(seed)
    rgb = np.zeros((n, size, size, 3), np.uint8)
    lab = np.zeros((n, size, size), np.uint8)
    for k in range(n):
        m = np.full((size, size), label_id("road"), np.uint8)
        for name, count, lo, hi in (("building", 2, 8, 20), ("grass", 2, 6, 16), ("water", 1, 5, 12),
                                    ("vehicle", 3, 3, 5), ("street_furniture", 3, 2, 3)):
            for _ in range(int(rng.integers(1, count + 1))):
                h, w = rng.integers(lo, hi + 1, 2)
                y, x = rng.integers(0, size - h), rng.integers(0, size - w)
                m[y:y + h, x:x + w] = label_id(name)
        col = np.zeros((size, size, 3))
        for name, c in _COLOURS.items():
            col[m == label_id(name)] = c
        rgb[k] = np.clip(col + rng.normal(0, 10, col.shape), 0, 255).astype(np.uint8)
        lab[k] = m
    height = np.zeros(lab.shape, np.float16)
    for name, h in _HEIGHTS.items():
        height[lab == label_id(name)] = h
    counts = np.bincount(lab.ravel(), minlength=NUM_CLASSES)
    altitude = np.linspace(20.0, 190.0, n)
    pose = np.zeros((n, 6))
    pose[:, 2] = altitude  # nadir views of the flat scene, through the configured camera's focal length
    intrinsics = np.tile([320.0, 320.0, (size - 1) / 2, (size - 1) / 2], (n, 1))
    return ds.ImageSet(rgb, lab, altitude, np.full(n, -1), counts, height, pose, intrinsics)


@pytest.fixture(scope="module")
def tiny_cfg():
    return load_config(overrides={"segmentation": {
        "width": 0.25, "batch_size": 4, "eval_every": 10, "eval_images": 4, "warmup_steps": 3,
        "learning_rate": 1e-2, "min_band_pixels": 20, "checkpoint_every": 3, "threads": 1}})


@pytest.fixture(scope="module")
def images():
    return {"train": synthetic_images(12, seed=1), "val": synthetic_images(4, seed=2),
            "test": synthetic_images(4, seed=3)}


@pytest.fixture(scope="module")
def trained(tiny_cfg, images, tmp_path_factory):
    out = tmp_path_factory.mktemp("weights") / "tiny.pt"
    result = train(None, out, tiny_cfg, steps=40, images=images, threads=1, progress=False, log=None)
    return result, out


# ---------------------------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------------------------


def test_output_modes_and_odd_sizes():
    # GIVEN a tiny net WHEN run in each mode on an odd-sized batch THEN the shapes are at input size
    model = BiSeNet(TINY).eval()
    x = torch.rand(2, 3, 37, 53) * 255
    with torch.inference_mode():
        main, aux16, aux32 = model(x, mode="train")
        logits = model(x, mode="eval")
        prob = model(x, mode="prob")
    for t in (main, aux16, aux32, logits, prob):
        assert t.shape == (2, NUM_CLASSES, 37, 53)
    assert torch.allclose(main, logits)
    assert torch.allclose(prob.sum(1), torch.ones(2, 37, 53), atol=1e-5)
    model.temperature.fill_(2.0)  # a higher temperature flattens the posterior
    with torch.inference_mode():
        flat = model(x, mode="prob")
    assert flat.max() < prob.max()
    assert torch.allclose(flat, torch.softmax(logits / 2.0, 1), atol=1e-6)
    with pytest.raises(InputError, match="aux_mode"):
        model(x, mode="test")
    with pytest.raises(InputError, match=r"\(N, 3, H, W\)"):
        model(torch.rand(1, 4, 32, 32))


def test_init_is_seeded_and_leaves_global_rng_alone():
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    a, b, c = BiSeNet(TINY, seed=7), BiSeNet(TINY, seed=7), BiSeNet(TINY, seed=8)
    assert torch.equal(torch.random.get_rng_state(), before)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_width_scales_parameters_and_spec_round_trips():
    small, big = BiSeNet(BiSeNetSpec(width=0.5)), BiSeNet(BiSeNetSpec(width=1.0))
    n_small = sum(p.numel() for p in small.parameters())
    n_big = sum(p.numel() for p in big.parameters())
    assert 1.0e6 < n_big < 1.6e6 and n_small < n_big / 2.5
    spec = BiSeNetSpec(width=0.75)
    assert BiSeNetSpec.from_dict(json.loads(json.dumps(spec.as_dict()))) == spec
    with pytest.raises(InputError, match="width"):
        BiSeNetSpec(width=0.0)
    with pytest.raises(InputError, match="unknown BiSeNet architecture keys"):
        BiSeNetSpec.from_dict({"depth": 3})


def test_detail_head_refines_at_a_quarter_of_the_input_resolution():
    # GIVEN a tiny net with a detail head whose (zero-initialised) classifier is then set non-zero
    model = BiSeNet(respec(TINY, detail=16), seed=2).eval()
    plain = BiSeNet(TINY, seed=2).eval()
    assert model.detail is not None and plain.detail is None
    assert torch.count_nonzero(model.detail.classifier.weight) == 0
    x = torch.rand(1, 3, 64, 64) * 255
    with torch.inference_mode():
        before = model(x, mode="eval")
        torch.nn.init.constant_(model.detail.classifier.bias, 0.0)
        torch.nn.init.normal_(model.detail.classifier.weight, 0.0, 1.0,
                              generator=torch.Generator().manual_seed(0))
        after = model(x, mode="eval")
    # THEN the correction changes the logits, and varies within an 8 x 8 cell of the 1/8 grid
    delta = (after - before)[0, 0]
    assert delta.abs().max() > 1e-3
    cell = delta[16:24, 16:24]
    assert cell.max() - cell.min() > 1e-3
    with pytest.raises(InputError, match="detail must be an integer >= 0.*-1"):
        BiSeNetSpec(detail=-1)
    # an old sidecar without the key reads as the paper's network
    old = {k: v for k, v in TINY.as_dict().items() if k != "detail"}
    assert BiSeNetSpec.from_dict(old).detail == 0


def test_detail_head_grafted_onto_trained_weights_keeps_their_output(tmp_path):
    # GIVEN weights without a detail head (non-trivial BatchNorm statistics)
    from landsite.segmentation.train import _start_from
    source = BiSeNet(TINY, seed=4)
    gen = torch.Generator().manual_seed(1)
    for m in source.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.num_features, generator=gen) - 0.5)
    path = tmp_path / "plain.pt"
    save_weights(source.eval(), path)
    # WHEN a model with a detail head starts from them
    model = BiSeNet(respec(TINY, detail=16), seed=9)
    record = _start_from(path, model)
    # THEN its output is exactly theirs, and the lineage says what was added
    x = torch.rand(2, 3, 40, 72, generator=gen) * 255
    with torch.inference_mode():
        assert torch.equal(model.eval()(x, mode="eval"), source(x, mode="eval"))
    assert record["grafted"] == "detail head of 16 channels added"
    assert lineage(record)[0].endswith("; detail head of 16 channels added.")
    # the other way round, or another detail width, is refused naming both architectures
    save_weights(model, tmp_path / "detail.pt")
    with pytest.raises(ConfigError, match="detail"):
        _start_from(tmp_path / "detail.pt", BiSeNet(TINY))
    with pytest.raises(ConfigError, match="'detail': 24"):
        _start_from(tmp_path / "detail.pt", BiSeNet(respec(TINY, detail=24)))


@pytest.mark.slow
def test_height_channel_grafted_onto_rgb_weights_keeps_their_output(tmp_path):
    # GIVEN RGB-only weights with non-trivial BatchNorm statistics
    from landsite.segmentation.train import _start_from
    source = BiSeNet(respec(TINY, detail=16), seed=4)
    gen = torch.Generator().manual_seed(2)
    for m in source.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.num_features, generator=gen) - 0.5)
    save_weights(source.eval(), tmp_path / "rgb.pt")
    # WHEN a model that also reads heights starts from them
    model = BiSeNet(respec(TINY, detail=16, height=True), seed=9)
    record = _start_from(tmp_path / "rgb.pt", model)
    assert record["grafted"] == "height channel added"
    # THEN whatever the heights, its output is exactly the RGB model's (zero kernels on the channel)
    rgb = torch.rand(2, 3, 40, 72, generator=gen) * 255
    height = torch.rand(2, 1, 40, 72, generator=gen) * 30
    with torch.inference_mode():
        assert torch.equal(model.eval()(torch.cat([rgb, height], 1), mode="eval"), source(rgb, mode="eval"))
        # and once the kernels are trained, the heights (NaN read as 0, beyond 100 m clipped) matter
        for key in ("spatial_path.blocks.0.0.weight", "context_path.backbone.stem.0.weight"):
            model.state_dict()[key][:, 3].normal_(0.0, 1.0, generator=gen)
        a = model(torch.cat([rgb, height], 1), mode="eval")
        assert (a - source(rgb, mode="eval")).abs().max() > 1e-3
        nan = torch.cat([rgb, torch.full_like(height, float("nan"))], 1)
        assert torch.equal(model(nan, mode="eval"), model(torch.cat([rgb, 0 * height], 1), mode="eval"))
        assert torch.equal(model(torch.cat([rgb, height + 1e4], 1), mode="eval"),
                           model(torch.cat([rgb, torch.full_like(height, 100.0)], 1), mode="eval"))
    with pytest.raises(InputError, match=r"\(N, 4, H, W\) \(RGB and height\)"):
        model(rgb)
    # a height model cannot start an RGB-only one
    save_weights(model, tmp_path / "height.pt")
    with pytest.raises(ConfigError, match="height"):
        _start_from(tmp_path / "height.pt", BiSeNet(respec(TINY, detail=16)))
    with pytest.raises(InputError, match="height must be true or false"):
        BiSeNetSpec(height=1)
    assert BiSeNetSpec.from_dict(TINY.as_dict() | {"height": True}).in_channels == 4


def test_batchnorm_folding_keeps_outputs():
    model = BiSeNet(TINY, seed=3)
    gen = torch.Generator().manual_seed(0)
    for m in model.modules():  # non-trivial running statistics
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.num_features, generator=gen) - 0.5)
            m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
    model.eval()
    x = torch.rand(1, 3, 64, 64, generator=gen) * 255
    with torch.inference_mode():
        ref = model(x, mode="eval")
        fused = fuse_batchnorm(model)(x, mode="eval")
    assert torch.allclose(ref, fused, atol=1e-4)
    with pytest.raises(InputError, match="eval mode"):
        fuse_batchnorm(BiSeNet(TINY).train())


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_tiny_model_training_loss_falls(trained):
    result, out = trained
    losses = [h["loss"] for h in result.history]
    assert len(losses) == 40
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5])
    side = result.sidecar
    assert 0.05 <= side["temperature"] <= 20.0
    for key in ("miou", "landable_accuracy", "ece", "ece_landable", "bands"):
        assert key in side["metrics"]
    assert side["metrics"]["miou"] > 0.2   # chance level for 6 classes is far lower
    assert json.loads(sidecar_path(out).read_text())["sha256"] == side["sha256"]
    # a height-reading model's card says how it fares on degraded depth
    assert side["arch"]["height"] is True
    assert set(side["robustness"]) == set(height_variants(tiny_cfg))
    assert "person_recall" in side["robustness"]["altitude bias +1 m, navigation's ground"]
    card = model_card(side)
    assert "## Depth robustness" in card and "| no depth (heights unknown) |" in card
    assert "| as flown |" in card and "| altitude bias -2 m, ground from the depth |" in card
    assert "height above the ground" in card and "navigation's ground for 10% of the images" in card


def test_heights_as_flown():
    # GIVEN nadir views of flat scenes with exact heights (roofs 15 m, cars 1.5 m, booths 2.5 m)
    cfg = load_config()
    ims = synthetic_images(6, size=128, seed=4)  # 16 tiles of the ground estimate each
    exact = ims.height.astype(np.float32)
    err = ds.NavigationError(vertical=0.8, pitch=np.radians(0.5), roll=np.radians(-0.3))
    k = 3
    # WHEN flown with a wrong navigation THEN the navigation's ground carries its error, the
    # ground from the depth does not
    nav = ds.flown_heights(exact[k], ims.pose[k], ims.intrinsics[k], err, ground="navigation")
    est = ds.flown_heights(exact[k], ims.pose[k], ims.intrinsics[k], err)
    assert np.abs(nav - exact[k]).mean() > 0.5 and np.abs(est - exact[k]).max() < 0.02
    level = ds.flown_heights(exact[k], ims.pose[k], ims.intrinsics[k], ds.NavigationError(vertical=0.8),
                             ground="navigation")
    np.testing.assert_allclose(level, exact[k] + 0.8, atol=1e-3)
    # depth noise of 2% of the range moves the heights by about 2% of the depth
    normal = np.random.default_rng(0).standard_normal(exact[k].shape)
    noisy = ds.flown_heights(exact[k], ims.pose[k], ims.intrinsics[k], ds.NavigationError(),
                             ground="navigation", noise=0.02, normal=normal)
    rel = (noisy - exact[k]) / (ims.altitude[k] - exact[k])
    assert np.std(rel) == pytest.approx(0.02, rel=0.05)
    # a split flown with the configured errors is seeded, keeps the other arrays and drops the pose
    a, b = ds.flown_split(ims, cfg, seed=1), ds.flown_split(ims, cfg, seed=1)
    assert np.array_equal(a.height, b.height) and a.rgb is ims.rgb and a.pose is None
    assert np.abs(a.height - exact).max() < 0.05
    assert ds.flown_split(a, cfg) is a  # no pose: already flown
    biased = ds.flown_split(ims, cfg, vertical=2.0, ground="navigation")
    assert np.median(biased.height - exact) == pytest.approx(2.0, abs=0.3)
    with pytest.raises(InputError, match="ground must be"):
        ds.flown_heights(exact[k], ims.pose[k], ims.intrinsics[k], err, ground="prior")
    # in training every sample is flown: a navigation error, a ground, depth noise
    data = ds.ShardDataset(images=ims, cfg=cfg, seed=0)
    h1, h2 = data.sample(2, 0)[2], data.sample(2, 1)[2]
    assert h1.dtype == np.float32 and not np.array_equal(h1, h2)


def test_resume_continues_bit_identically(tiny_cfg, images, tmp_path):
    # GIVEN one 6-step run, and another stopped at step 3 and resumed from its checkpoint
    kw = {"images": images, "threads": 1, "progress": False, "log": None}
    full = train(None, None, tiny_cfg, steps=6, checkpoint=tmp_path / "a.ckpt", **kw)
    half = train(None, None, tiny_cfg, steps=6, checkpoint=tmp_path / "b.ckpt", stop_at=3, **kw)
    assert half.weights is None and half.steps == 3
    rest = train(None, None, tiny_cfg, steps=6, checkpoint=tmp_path / "b.ckpt", resume=True, **kw)
    # THEN the weights and the loss history are the same
    a, b = full.model.state_dict(), rest.model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert [h["loss"] for h in full.history] == [h["loss"] for h in rest.history]
    # a checkpoint of other settings is refused
    with pytest.raises(ConfigError, match="seed"):
        train(None, None, tiny_cfg, steps=6, checkpoint=tmp_path / "b.ckpt", resume=True, seed=1, **kw)


def test_fine_tuning_starts_from_the_given_weights(trained, tiny_cfg, images, tmp_path):
    # GIVEN the tiny trained weights, WHEN a run starts from them (learning rate 0: no change)
    _, source = trained
    kw = {"images": images, "threads": 1, "progress": False, "log": None}
    still = replace(tiny_cfg, segmentation={"learning_rate": 1e-12})
    out = tmp_path / "tuned.pt"
    tuned = train(None, out, still, steps=2, init=source, **kw)
    # THEN it starts where they ended: the first loss is far below a fresh run's first loss
    fresh = train(None, None, tiny_cfg, steps=2, **kw)
    assert tuned.history[0]["loss"] < 0.8 * fresh.history[0]["loss"]
    # and the weights are (up to the negligible step) the source's, the lineage recorded
    src, _ = load_weights(source)
    a, b = dict(src.named_parameters()), dict(tuned.model.named_parameters())  # BN statistics move
    assert a.keys() == b.keys() and all(torch.allclose(a[k], b[k], atol=1e-5) for k in a)
    lineage = tuned.sidecar["training"]["init"]
    assert lineage["sha256"] == read_sidecar(source)["sha256"] and lineage["steps"] == 40
    card = model_card(tuned.sidecar)
    assert "Fine-tuned from `tiny.pt`" in card
    # the card compares it with its source on the same images: the same weights, the same figures
    before, after = tuned.sidecar["init_scores"], tuned.sidecar["robustness"]
    assert before["as flown"]["miou"] == pytest.approx(tuned.sidecar["metrics"]["miou"], abs=0.02)
    assert set(before) == {"as flown", *after}
    assert "## Against the weights it was fine-tuned from" in card and "| as flown |" in card
    # a source of another width is refused, naming both
    with pytest.raises(ConfigError, match="width"):
        train(None, None, replace(tiny_cfg, segmentation={"width": 0.5}), steps=1, init=source, **kw)


def test_configured_weights_are_the_ones_flown(trained):
    from landsite.app.parts import default_sensor, make_segmenter

    _, path = trained
    cfg = load_config(overrides={"segmentation": {"weights": str(path)}})
    assert default_sensor(cfg) == "bisenet"
    seg = make_segmenter("bisenet", None, cfg, 0)
    assert seg.weights == path and seg.sha256 == read_sidecar(path)["sha256"]  # mission.json's record
    assert BiSeNetSegmenter.from_model(trained[0].model, threads=1).sha256 is None


def test_class_weights_known_answers():
    n = np.array([100.0, 10.0, 1.0])
    w = class_weights(n, "median_frequency", power=1.0, max_ratio=1000.0)
    assert np.allclose(w / w[1], [0.1, 1.0, 10.0])
    assert np.isclose(np.sum(w * n) / n.sum(), 1.0)       # pixel-weighted mean 1
    clipped = class_weights(n, "median_frequency", power=1.0, max_ratio=10.0)
    assert np.isclose(clipped.max() / clipped.min(), 10.0)
    sq = class_weights(n, "median_frequency", power=0.5, max_ratio=1000.0)
    assert np.allclose(sq / sq[1], [0.1**0.5, 1.0, 10.0**0.5])
    en = class_weights(n, "effective_number", power=1.0, max_ratio=1000.0)
    assert en[2] > en[1] > en[0]
    assert np.all(class_weights(n, "none") == 1.0)
    with pytest.raises(InputError, match="class weighting"):
        class_weights(n, "inverse")


def test_loss_ignores_pixels_and_ohem_selects_hard_ones():
    logits = torch.zeros(1, NUM_CLASSES, 2, 2)
    logits[0, 3] = 10.0                      # confident 'sidewalk' everywhere
    target = torch.tensor([[[3, 3], [5, IGNORE]]])
    plain = SegmentationLoss()(logits, target)
    hard_pixel = torch.nn.functional.cross_entropy(logits[:, :, 1, 0], target[:, 1, 0])
    easy_pixel = torch.nn.functional.cross_entropy(logits[:, :, 0, 0], target[:, 0, 0])
    assert torch.isclose(plain, (2 * easy_pixel + hard_pixel) / 3)
    assert torch.isclose(SegmentationLoss(ohem=True)(logits, target), hard_pixel)


def test_learning_rate_schedules():
    assert learning_rate(0, 100, 1.0, 10, "poly") == pytest.approx(0.1)
    assert learning_rate(9, 100, 1.0, 10, "poly") == pytest.approx(1.0)
    assert learning_rate(100, 100, 1.0, 10, "poly") == pytest.approx(0.0)
    assert learning_rate(55, 100, 1.0, 10, "cosine") == pytest.approx(0.5)
    with pytest.raises(InputError, match="schedule"):
        learning_rate(5, 10, 1.0, 0, "step")


# ---------------------------------------------------------------------------------------------
# Weights files and the segmenter
# ---------------------------------------------------------------------------------------------


def _frame(rgb: np.ndarray, altitude: float = 30.0, box: float = 0.0):
    """A nadir RGB-D Frame over flat ground at z = 0, a box ``box`` m tall filling the middle."""
    from landsite.sensing.camera import BodyPose, Frame, Intrinsics, camera_to_world

    h, w = rgb.shape[:2]
    depth = np.full((h, w), altitude, np.float32)
    depth[h // 4:h - h // 4, w // 4:w - w // 4] -= box
    pose = BodyPose(0.0, 0.0, altitude)
    k = Intrinsics.from_hfov(w, h, np.pi / 2)
    return Frame(rgb, depth, camera_to_world(pose), k, 0.0, altitude, pose)


def test_segmenter_any_size_and_batches(trained):
    _, out = trained
    seg = segmenter_of(out, threads=1, batch_frames=2)
    assert seg.reads_height
    rng = np.random.default_rng(0)
    shapes = [(37, 53), (32, 32), (37, 53), (1, 1), (37, 53)]
    frames = [_frame(rng.integers(0, 256, (*s, 3), dtype=np.uint8), box=12.0) for s in shapes]
    probs = seg.segment_batch(frames)
    for p, s in zip(probs, shapes, strict=True):
        assert p.dtype == np.float32 and p.shape == (NUM_CLASSES, *s)
        assert np.allclose(p.sum(0), 1.0, atol=1e-5) and p.min() >= 0.0
    assert np.allclose(seg.segment(frames[0]), probs[0], atol=1e-6)  # batching changes nothing
    # the heights are read: the same image over flat ground gives other probabilities
    assert np.abs(seg.segment(_frame(frames[0].rgb)) - probs[0]).max() > 1e-4
    heights = frame_heights(frames[0])[None]
    assert np.allclose(seg.predict(frames[0].rgb[None], heights)[0], probs[0], atol=1e-6)
    assert seg.temperature == pytest.approx(trained[0].sidecar["temperature"])
    # a bare image has no depth: refused, saying why
    with pytest.raises(InputError, match="bare image.*height"):
        seg.segment(frames[0].rgb)
    with pytest.raises(InputError, match="heights must be float"):
        seg.predict(frames[0].rgb[None], np.zeros((1, 5, 5), np.float32))
    # RGB-only weights take bare images, and a Frame works like its rgb
    plain = BiSeNetSegmenter.from_model(BiSeNet(TINY, seed=1).eval(), threads=1)
    assert not plain.reads_height
    assert np.allclose(plain.segment(frames[0]), plain.segment(frames[0].rgb), atol=1e-6)
    with pytest.raises(InputError, match="RGB only"):
        plain.predict(frames[0].rgb[None], frame_heights(frames[0])[None])


def test_the_segmenter_takes_its_configuration_and_restores_torchs_threads(trained):
    _, out = trained
    before = torch.get_num_threads()
    seg = segmenter_of(out, threads=before + 1, batch_frames=3)
    assert (seg.threads, seg.batch_frames, seg.weights) == (before + 1, 3, out)
    assert torch.get_num_threads() == before  # building it changes nothing process-wide
    seen = []
    forward = seg.model.forward
    seg.model.forward = lambda *a, **k: seen.append(torch.get_num_threads()) or forward(*a, **k)
    seg.segment(_frame(np.zeros((32, 32, 3), np.uint8)))
    assert seen == [before + 1] and torch.get_num_threads() == before  # set for the pass, restored
    with pytest.raises(InputError, match="cfg must be a SegmentationConfig"):
        BiSeNetSegmenter(str(out))


@pytest.mark.parametrize("bad, match", [
    (np.zeros((32, 32, 3), np.float32), "uint8"),
    (np.zeros((32, 32), np.uint8), r"\(H, W, 3\)"),
    (np.zeros((32, 32, 4), np.uint8), r"\(H, W, 3\)"),
    (np.zeros((0, 32, 3), np.uint8), "empty"),
    ([[1, 2, 3]], "Frame or an"),
])
def test_segmenter_rejects_bad_images(bad, match):
    seg = BiSeNetSegmenter.from_model(BiSeNet(TINY).eval(), threads=1)
    with pytest.raises(InputError, match=match):
        seg.segment(bad)


def test_weights_file_errors(trained, tmp_path):
    _, out = trained
    _, info = load_weights(out)
    assert info["arch"]["width"] == 0.25
    # tampered: one byte changed
    data = bytearray(out.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "tampered.pt"
    bad.write_bytes(bytes(data))
    sidecar_path(bad).write_text(sidecar_path(out).read_text())
    with pytest.raises(FileFormatError, match="tampered"):
        segmenter_of(bad)
    # a sidecar that is a directory
    odd = tmp_path / "odd.pt"
    odd.write_bytes(out.read_bytes())
    sidecar_path(odd).mkdir()
    with pytest.raises(FileFormatError, match=r"weights sidecar '.*odd.json' is a directory, not the JSON"):
        segmenter_of(odd)
    # corrupt but with a matching checksum: not a state dict
    import hashlib

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    side = json.loads(sidecar_path(out).read_text())
    side["sha256"] = hashlib.sha256(b"not a torch file").hexdigest()
    sidecar_path(junk).write_text(json.dumps(side))
    with pytest.raises(FileFormatError, match="not a readable state dict"):
        load_weights(junk)
    # weights of another architecture than the sidecar says
    other = tmp_path / "other.pt"
    save_weights(BiSeNet(BiSeNetSpec(width=0.5)), other)
    side = json.loads(sidecar_path(other).read_text())
    side["arch"]["width"] = 0.25
    sidecar_path(other).write_text(json.dumps(side))
    with pytest.raises(FileFormatError, match=r"does not fit its architecture: \d+ of another shape "
                                              r"\(the first '.*': \(\d+, .*\) in the file, \(\d+, .*\) in "
                                              r"the net\)"):
        load_weights(other)
    # a pickle of Python objects with a matching checksum: never unpickled, and torch's advice to
    # load it with weights_only=False is not passed on
    import io

    pickled = tmp_path / "pickled.pt"
    buf = io.BytesIO()
    torch.save({"conv.weight": torch.zeros(2), "note": object.__new__(BiSeNetSpec)}, buf)
    pickled.write_bytes(buf.getvalue())
    side = json.loads(sidecar_path(out).read_text())
    side["sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    sidecar_path(pickled).write_text(json.dumps(side))
    with pytest.raises(FileFormatError, match="holds pickled Python objects, not only tensors") as err:
        load_weights(pickled)
    assert "weights_only" not in str(err.value) and len(str(err.value)) < 300
    # a device in place of the weights file
    dev = tmp_path / "dev.pt"
    dev.symlink_to("/dev/zero")
    sidecar_path(dev).write_text(sidecar_path(out).read_text())
    with pytest.raises(FileFormatError, match="is a device, not a regular file"):
        load_weights(dev)
    # no sidecar, no file, bad sidecar
    lonely = tmp_path / "lonely.pt"
    lonely.write_bytes(out.read_bytes())
    with pytest.raises(FileFormatError, match="sidecar"):
        load_weights(lonely)
    sidecar_path(lonely).write_text("{not json")
    with pytest.raises(FileFormatError, match="not valid JSON"):
        load_weights(lonely)
    with pytest.raises(FileFormatError, match="does not exist"):
        load_weights(tmp_path / "missing.pt")


def test_weights_load_with_weights_only(trained):
    state = torch.load(trained[1], weights_only=True)
    assert "temperature" in state and state["temperature"].ndim == 0
    assert trained[1].stat().st_size < 10 * 2**20


# ---------------------------------------------------------------------------------------------
# Scores
# ---------------------------------------------------------------------------------------------


def _onehot(lab: np.ndarray, conf: float = 1.0) -> np.ndarray:
    p = np.full((NUM_CLASSES, *lab.shape), (1.0 - conf) / (NUM_CLASSES - 1), np.float32)
    np.put_along_axis(p, lab[None].astype(np.int64), conf, axis=0)
    return p


def test_scores_known_answers():
    road, side, furn = label_id("road"), label_id("sidewalk"), label_id("street_furniture")
    lab = np.full((10, 10), road, np.uint8)
    lab[:, 5:] = side
    lab[0, 0] = IGNORE
    pred = lab.copy()
    pred[pred == IGNORE] = road
    pred[:, 4] = side                        # column 4: road predicted as sidewalk (10 pixels)
    s = SegmentationScores(min_pixels=5, bands=(10.0, 50.0, 100.0))
    s.update(_onehot(pred, 0.8), lab, altitude=30.0)
    r = s.result()
    # road: 49 true (one ignored), 39 right; sidewalk: 50 true, 60 predicted
    assert r["iou"]["road"] == pytest.approx(39 / 49)
    assert r["iou"]["sidewalk"] == pytest.approx(50 / 60)
    assert r["miou"] == pytest.approx((39 / 49 + 50 / 60) / 2)
    assert r["pixel_accuracy"] == pytest.approx(89 / 99)
    # every pixel has confidence 0.8, accuracy 89/99
    assert r["ece"] == pytest.approx(abs(0.8 - 89 / 99))
    # road is unlandable, sidewalk landable: the 10 wrong pixels are the only landable errors
    assert r["landable_accuracy"] == pytest.approx(89 / 99)
    assert r["bands"][0]["images"] == 1 and r["bands"][1]["images"] == 0
    assert r["bands"][1]["miou"] is None
    # a class with too few pixels is marked, not averaged
    lab2 = lab.copy()
    lab2[9, 0] = furn
    s2 = SegmentationScores(min_pixels=5, bands=(10.0, 50.0, 100.0))
    s2.update(_onehot(np.where(lab2 == IGNORE, road, lab2)), lab2, altitude=30.0)
    r2 = s2.result()
    assert r2["iou"]["street_furniture"] is None and "street_furniture" in r2["too_few_pixels"]
    assert r2["miou"] == pytest.approx(1.0) and r2["furniture_recall"] == pytest.approx(1.0)
    assert LANDABLE[side] and not LANDABLE[road]


def test_quality_failures():
    good = {"miou": 0.8, "landable_accuracy": 0.97, "furniture_recall": 0.75, "ece": 0.03,
            "ece_landable": 0.02}
    assert quality_failures(good) == []
    worse = dict(good, miou=0.6, ece=0.2)
    fails = quality_failures(worse, reference=good, factor=0.9)
    assert len(fails) == 2 and fails[0].startswith("miou") and "ece" in fails[1]
    assert quality_failures(dict(good, furniture_recall=None))[0].startswith("furniture_recall")
    assert quality_failures(dict(good, ece=0.06)) != [] and quality_failures(dict(good, ece=0.06),
                                                                              ece_slack=0.02) == []


# ---------------------------------------------------------------------------------------------
# Data sets
# ---------------------------------------------------------------------------------------------


def _toy_city(seed: int, cfg=None) -> City:
    """A 40 m x 40 m hand-built city: road, a sidewalk strip with a booth, a 20 m tower, grass."""
    grid = Grid.covering(40.0, 40.0, 0.25)
    label = np.full(grid.shape, label_id("road"), np.uint8)
    height = np.zeros(grid.shape, np.float32)
    label[:, 100:120] = label_id("sidewalk")
    label[20:24, 108:112] = label_id("street_furniture")
    height[20:24, 108:112] = 2.5
    label[60:100, 20:60] = label_id("building")
    height[60:100, 20:60] = 20.0
    label[120:, 130:] = label_id("grass")
    rng = np.random.default_rng(seed)
    albedo = np.clip(rng.normal(120, 20, (*grid.shape, 3)), 0, 255).astype(np.uint8)
    return City(grid, height, label, albedo, seed)


def test_sample_view_geometry():
    cfg = load_config()
    city = _toy_city(0)
    rng = np.random.default_rng(0)
    from landsite.world.flight import surface_under

    for _ in range(20):
        v = training.sample_view(city, rng, cfg, 64)
        assert 10.0 <= v.altitude <= 250.0
        x, y, z = v.t_world_camera[:3, 3]
        assert surface_under(city, x, y, cfg.segmentation.clearance_m)[0] + 4.0 < z
        k = v.intrinsics
        assert (k.width, k.height) == (64, 64) and k.fx == pytest.approx(320.0)
        # the crop's centre ray meets the ground inside the city (when the footprint fits)
        ray = v.t_world_camera[:3, :3] @ np.array([(31.5 - k.cx) / k.fx, (31.5 - k.cy) / k.fy, 1.0])
        hit = v.t_world_camera[:3, 3] + ray * (z / -ray[2])
        assert -1e-6 <= hit[0] <= 40.0 + 1e-6 and -1e-6 <= hit[1] <= 40.0 + 1e-6


def test_write_and_read_rendered_dataset(tmp_path):
    # GIVEN three toy cities WHEN written as a data set THEN splits are by city and shards reload
    cfg = load_config(overrides={"segmentation": {"altitude_max_m": 60.0}})
    calls = []

    def factory(seed, c):
        calls.append(seed)
        return _toy_city(seed)

    m = training.write_dataset(tmp_path, 3, 2, cfg, size=32, first_city_seed=500, city_factory=factory,
                               soft=True)
    assert sorted(c["split"] for c in m["cities"]) == ["test", "train", "val"]
    assert len(m["images"]) == 6 and {i["city_seed"] for i in m["images"]} == {500, 501, 502}
    for im in m["images"]:
        assert im["split"] == next(c["split"] for c in m["cities"] if c["seed"] == im["city_seed"])
    train_set = ds.load_split(tmp_path, "train")
    assert train_set.rgb.shape == (2, 32, 32, 3) and train_set.label.dtype == np.uint8
    assert train_set.height.shape == (2, 32, 32) and train_set.height.dtype == np.float16
    assert np.all((train_set.altitude >= 10.0) & (train_set.altitude <= 60.0))
    with np.load(tmp_path / m["shards"][0]["file"]) as z:
        cov = z["coverage"]
        assert cov.shape == (2, NUM_CLASSES, 32, 32)
        assert np.all(np.abs(cov.sum(1).astype(int) - 255) <= NUM_CLASSES)   # fractions x 255
        assert np.mean(np.argmax(cov, axis=1) == z["label"]) > 0.99
    # a second run with the same request reuses the shards
    m2 = training.write_dataset(tmp_path, 3, 2, cfg, size=32, first_city_seed=500, city_factory=factory,
                                soft=True)
    assert len(calls) == 3 and m2["shards"] == m["shards"]
    # a damaged shard is caught
    shard = tmp_path / next(s["file"] for s in m["shards"] if s["split"] == "val")
    shard.write_bytes(shard.read_bytes()[:-10])
    with pytest.raises(FileFormatError, match="SHA-256"):
        ds.load_split(tmp_path, "val")
    with pytest.raises(InputError, match="at least 3 cities"):
        training.write_dataset(tmp_path / "x", 2, 1, cfg, city_factory=factory)


def test_rendered_heights_are_the_surface_above_the_ground():
    # GIVEN a nadir view 40 m above the toy city's 20 m tower, its edge in the image
    from landsite.sensing.camera import BodyPose, Mount, camera_to_world
    from landsite.world.render import Renderer

    city = _toy_city(0)
    x, y = (float(v) for v in city.grid.cell_centre(80, 60))      # the tower's east edge (cols 20:60)
    pose = BodyPose(x, y, 40.0, yaw=0.3)
    k = training.crop_intrinsics(load_config(), 32)
    view = training.View(pose, k, camera_to_world(pose, Mount()))
    arrays = training.render_views(Renderer(city, load_config().render), [view], np.random.default_rng(0))
    h, lab = arrays["height"][0].astype(np.float64), arrays["label"][0]
    # THEN the tower's roof reads 20 m, the ground beside it 0 m
    roof, ground = lab == label_id("building"), lab == label_id("road")
    assert roof.sum() > 100 and ground.sum() > 100
    assert np.median(h[roof]) == pytest.approx(20.0, abs=0.05)
    assert np.median(h[ground]) == pytest.approx(0.0, abs=0.05)


def test_batches_are_a_function_of_step(tiny_cfg, images):
    a = ds.ShardDataset(images=images["train"], cfg=tiny_cfg, seed=4)
    b = ds.ShardDataset(images=images["train"], cfg=tiny_cfg, seed=4)
    x5, y5, h5 = a.batch(5, 4)
    a.batch(6, 4)
    x5b, y5b, h5b = b.batch(5, 4)
    assert np.array_equal(x5, x5b) and np.array_equal(y5, y5b) and np.array_equal(h5, h5b)
    assert h5.shape == y5.shape and h5.dtype == np.float32
    # one epoch visits every image once
    idx = np.concatenate([a.batch_indices(s, 4) for s in range(3)])
    assert sorted(idx.tolist()) == list(range(12))
    assert not np.array_equal(a.batch(0, 4)[0], ds.ShardDataset(images=images["train"], cfg=tiny_cfg,
                                                                 seed=5).batch(0, 4)[0])


def test_augmentation_keeps_pixels_and_labels_together():
    # labels encoded in the colour: flips and rotations must move both alike
    cfg = load_config(overrides={"segmentation": {"scale_min": 1.0, "scale_max": 1.0, "jitter": 0.0}})
    rng = np.random.default_rng(0)
    lab = rng.integers(0, NUM_CLASSES, (16, 16)).astype(np.uint8)
    rgb = np.repeat((lab * 20)[..., None], 3, axis=2).astype(np.uint8)
    height = (lab * 3.0).astype(np.float16)
    exact = replace(cfg, segmentation={"height_noise": 0.0})
    for k in range(8):
        r, lab2, h2 = ds.augment(rgb, lab, np.random.default_rng(k), exact, height, 80.0)
        assert np.array_equal(r[..., 0], lab2 * 20) and np.array_equal(h2, lab2 * 3.0)
        assert ds.augment(rgb, lab, np.random.default_rng(k), exact)[2] is None
    # the height noise: sd = height_noise x the distance from the camera (80 m - height)
    noisy = replace(cfg, segmentation={"height_noise": 0.01})
    r, lab2, h2 = ds.augment(rgb, lab, np.random.default_rng(0), noisy, np.zeros((16, 16), np.float16), 80.0)
    big = ds.augment(np.zeros((200, 200, 3), np.uint8), np.zeros((200, 200), np.uint8),
                     np.random.default_rng(1), noisy, np.zeros((200, 200)), 80.0)[2]
    assert np.std(big) == pytest.approx(0.8, rel=0.03) and abs(np.mean(big)) < 0.02
    # an unknown altitude (NaN, a user's image): no noise
    assert np.array_equal(ds.augment(rgb, lab, np.random.default_rng(3), noisy, height)[2],
                          ds.augment(rgb, lab, np.random.default_rng(3), exact, height, 80.0)[2])
    zoom = load_config(overrides={"segmentation": {"scale_min": 0.5, "scale_max": 2.0, "height_noise": 0.0}})
    for k in range(8):
        r, lab2, h2 = ds.augment(rgb, lab, np.random.default_rng(k), zoom, height, 80.0)
        assert r.shape == rgb.shape and r.dtype == np.uint8 and lab2.shape == lab.shape
        assert set(np.unique(lab2)) <= set(np.unique(lab)) | {IGNORE}
        valid = lab2 != IGNORE
        assert np.array_equal(h2[valid], lab2[valid] * 3.0) and np.all(h2[~valid] == 0.0)


def test_user_folder_dataset(tmp_path):
    from PIL import Image

    (tmp_path / "images").mkdir()
    (tmp_path / "labels").mkdir()
    rng = np.random.default_rng(0)
    for k in range(4):
        img = rng.integers(0, 256, (40, 70, 3), dtype=np.uint8)
        Image.fromarray(img).save(tmp_path / "images" / f"a{k}.png")
        mask = rng.choice([0, 1, 7], (40, 70)).astype(np.uint8)
        Image.fromarray(mask).save(tmp_path / "labels" / f"a{k}.png")
    mapping = tmp_path / "map.toml"
    mapping.write_text('[labels]\n0 = "road"\n1 = "building"\n7 = "ignore"\n[altitude_m]\na0 = 30.0\n')
    m = ds.write_user_dataset(tmp_path, mapping, tmp_path / "out", size=32)
    assert {s["split"] for s in m["shards"]} == {"train", "val", "test"}
    sources = {}
    for im in m["images"]:
        sources.setdefault(im["source"], set()).add(im["split"])
    assert all(len(v) == 1 for v in sources.values())          # one image, one split
    tr = ds.load_split(tmp_path / "out", "train")
    assert set(np.unique(tr.label)) <= {label_id("road"), label_id("building"), IGNORE}
    # colour masks and unmapped values
    assert ds.convert_mask(np.array([[[255, 0, 0]]], np.uint8), {(255, 0, 0): 1})[0, 0] == 1
    mapping.write_text('[labels]\n0 = "road"\n1 = "building"\n')
    with pytest.raises(InputError, match=r"not in the label mapping: \[7\]"):
        ds.write_user_dataset(tmp_path, mapping, tmp_path / "out2", size=32)
    mapping.write_text('[labels]\n0 = "roads"\n')
    with pytest.raises(InputError, match="unknown label name 'roads'"):
        ds.read_label_mapping(mapping)


# ---------------------------------------------------------------------------------------------
# The quality check of a weights file, and the command line
# ---------------------------------------------------------------------------------------------


def test_check_weights_renders_the_check_set_and_compares_with_the_card(trained, tmp_path, monkeypatch):
    monkeypatch.setenv("LANDSITE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setitem(training.CHECK_SET, "cities", 1)
    monkeypatch.setitem(training.CHECK_SET, "frames_per_city", 4)
    _, out = trained
    copy = tmp_path / "w.pt"
    copy.write_bytes(out.read_bytes())
    side = json.loads(sidecar_path(out).read_text())
    side["test_city_seeds"] = [7]
    side["dataset_config"] = load_config(overrides={"city": {"size_m": 120.0}}).model_dump(mode="json")
    side.pop("check", None)
    sidecar_path(copy).write_text(json.dumps(side))
    cfg = load_config(overrides={"segmentation": {"image_size_px": 64, "min_band_pixels": 20}})
    with pytest.raises(FileFormatError, match="no check-set figures"):
        training.check_weights(copy, cfg=cfg)
    check = training.measure_check_set(segmenter_of(copy), side, cfg)
    assert check["metrics"]["images"] == 4 and check["metrics"]["pixels"] == 4 * 64 * 64
    alts = [b["images"] for b in check["metrics"]["bands"]]
    assert sum(alts) == 4 and alts[-1] == 0                     # spread over 10-200 m only
    side["check"] = check
    sidecar_path(copy).write_text(json.dumps(side))
    report = training.check_weights(copy, cfg=cfg)              # the same set again: same figures
    # (a 120 m city has no street furniture: that figure is "not measured", every other one passes)
    assert all("not measured" in f for f in report.failures), report.failures
    assert report.measured["miou"] == pytest.approx(check["metrics"]["miou"])
    side["check"] = dict(check, metrics=dict(check["metrics"], miou=1.0, ece=0.0))  # no tiny net matches
    sidecar_path(copy).write_text(json.dumps(side))
    assert any(f.startswith("miou") for f in training.check_weights(copy, cfg=cfg).failures)
    side["test_city_seeds"] = []
    sidecar_path(copy).write_text(json.dumps(side))
    with pytest.raises(FileFormatError, match="no test cities"):
        training.measure_check_set(segmenter_of(copy), side, cfg)


def test_command_line_dataset_and_training(tmp_path, capsys):
    from PIL import Image

    from landsite.cli import main

    rng = np.random.default_rng(1)
    for sub in ("images", "labels"):
        (tmp_path / "user" / sub).mkdir(parents=True)
    for k in range(3):
        Image.fromarray(rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)).save(
            tmp_path / "user" / "images" / f"i{k}.png")
        Image.fromarray(rng.choice([0, 1], (32, 32)).astype(np.uint8)).save(
            tmp_path / "user" / "labels" / f"i{k}.png")
    (tmp_path / "map.json").write_text(json.dumps({"labels": {"0": "grass", "1": "tree"}}))
    (tmp_path / "tiny.toml").write_text("[segmentation]\nbatch_size = 2\nthreads = 1\nwarmup_steps = 1\n")
    assert main(["dataset", "--from-folder", str(tmp_path / "user"), "--mapping", str(tmp_path / "map.json"),
                 "--out", str(tmp_path / "data"), "--size", "32"]) == 0
    out = tmp_path / "w" / "net.pt"
    # a user's folder has no depth: a height-reading model is refused, naming the way out
    assert main(["train-segmenter", "--data", str(tmp_path / "data"), "--out", str(out), "--steps", "2",
                 "--width", "0.25", "--no-progress", "--config", str(tmp_path / "tiny.toml")]) == 2
    assert "no height channel" in capsys.readouterr().err
    assert main(["train-segmenter", "--data", str(tmp_path / "data"), "--out", str(out), "--steps", "2",
                 "--width", "0.25", "--detail", "16", "--no-height", "--no-progress",
                 "--config", str(tmp_path / "tiny.toml"), "--card", str(tmp_path / "card.md")]) == 0
    assert out.exists() and sidecar_path(out).exists() and (tmp_path / "data" / "checkpoints").is_dir()
    assert read_sidecar(out)["arch"]["detail"] == 16 and read_sidecar(out)["arch"]["height"] is False
    assert "model card" in (tmp_path / "card.md").read_text()
    with pytest.raises(SystemExit) as exc:  # argparse's refusal, with the configuration's range
        main(["train-segmenter", "--data", str(tmp_path / "data"), "--out", str(out), "--detail", "-1"])
    assert exc.value.code == 2
    assert "argument --detail: the value must be an integer in [0, 1024], got -1" in capsys.readouterr().err
    assert main(["train-segmenter", "--data", str(tmp_path / "nowhere"), "--out", str(out)]) == 2


@pytest.mark.slow
def test_shipped_weights_reach_the_model_card_floor():
    """The shipped model, on fresh frames of two of its unseen test cities, reaches 0.9 x every
    model-card figure (ECE: at most the card's / 0.9 plus a small-sample slack)."""
    from landsite.segmentation.segmenter import SHIPPED_WEIGHTS

    assert SHIPPED_WEIGHTS.exists(), "no shipped weights in the package"
    report = training.check_weights()
    assert report.failures == [], report.failures
    assert report.measured["miou"] >= 0.9 * report.card["miou"]
    assert report.card["miou"] > 0.4          # the card's own check-set figure is not a degenerate one
