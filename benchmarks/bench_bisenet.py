"""BiSeNet: inference frames/s at 640 x 480 with 2 threads, peak memory, training images/s at 256 x 256.

Uses the shipped weights when present (else a seeded random initialisation: same cost). Baselines in
the same run: the plain (BatchNorm not folded) forward pass for inference, the same network without
its detail head, and without its height channel (the paper's BiSeNet reads neither), and the inference
forward pass of the same batch for a training step. Frames are RGB-D: the segmenter's time includes
turning depth and pose into heights. The GPU is measured too when one is present.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from benchmarks.harness import Results, best_time, peak_rss_mib


def main(results: Results) -> None:
    import torch

    from landsite.config import load_config
    from landsite.segmentation.bisenet import BiSeNet, BiSeNetSpec, count_parameters, network_input
    from landsite.segmentation.dataset import ImageSet, ShardDataset
    from landsite.segmentation.segmenter import SHIPPED_WEIGHTS, BiSeNetSegmenter, load_weights
    from landsite.segmentation.train import SegmentationLoss, param_groups, to_tensors
    from landsite.sensing.camera import BodyPose, Frame, Intrinsics, camera_to_world
    from landsite.sensing.ground import frame_heights

    cfg = load_config()
    sc = cfg.segmentation
    torch.set_num_threads(2)
    if SHIPPED_WEIGHTS.exists():
        model, _ = load_weights(SHIPPED_WEIGHTS)
        note = "shipped weights"
    else:
        model = BiSeNet(BiSeNetSpec(width=sc.width, detail=sc.detail, height=sc.height), seed=0)
        note = "random init (no shipped weights)"
    seg = BiSeNetSegmenter.from_model(model, device="cpu", threads=2)
    n_par = count_parameters(model)
    rng = np.random.default_rng(0)
    k = Intrinsics.from_hfov(640, 480, np.radians(cfg.camera.hfov_deg))
    pose = BodyPose(0.0, 0.0, 60.0)
    depth = np.full((480, 640), 60.0, np.float32) - rng.uniform(0, 20, (480, 640)).astype(np.float32)
    frame = Frame(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), depth, camera_to_world(pose), k,
                  0.0, 60.0, pose)
    model.eval()
    heights = frame_heights(frame)[None] if model.spec.height else None
    x = network_input(frame.rgb[None], heights).contiguous()

    def plain() -> None:
        with torch.inference_mode():
            model(x, mode="prob")

    rss0 = peak_rss_mib()
    t_seg = best_time(lambda: seg.segment(frame), repeat=5)
    rss1 = peak_rss_mib()
    t_plain = best_time(plain, repeat=5)
    results.add(f"segment 640x480, width {model.spec.width:g} ({n_par} params), 2 threads", t_seg,
                target=1 / 8, baseline="plain forward", baseline_seconds=t_plain, memory_mib=rss1,
                note=f"{1 / t_seg:.1f} fps (plain {1 / t_plain:.1f} fps); peak RSS +{rss1 - rss0:.0f} MiB; "
                     f"{note}")
    if model.spec.detail:
        paper = BiSeNet(dataclasses.replace(model.spec, detail=0), seed=0)
        bare = BiSeNetSegmenter.from_model(paper, device="cpu", threads=2)
        t_bare = best_time(lambda: bare.segment(frame), repeat=5)
        results.add(f"segment 640x480 with the detail head ({model.spec.detail} channels)", t_seg,
                    baseline="no detail head", baseline_seconds=t_bare,
                    note=f"{1 / t_bare:.1f} fps without it; {n_par - count_parameters(paper)} parameters")
    if model.spec.height:
        rgb_only = BiSeNetSegmenter.from_model(BiSeNet(dataclasses.replace(model.spec, height=False), seed=0),
                                               device="cpu", threads=2)
        t_rgb = best_time(lambda: rgb_only.segment(frame), repeat=5)
        t_h = best_time(frame.height, repeat=5)
        results.add("segment 640x480 with the height channel", t_seg, baseline="RGB only",
                    baseline_seconds=t_rgb, note=f"{1 / t_rgb:.1f} fps RGB only; depth to heights "
                    f"{t_h * 1e3:.1f} ms of it")

    # training step: batch of 256 x 256, forward (main + aux), loss, backward, AdamW
    size, b = sc.image_size_px, sc.batch_size
    heights = rng.uniform(0, 20, (32, size, size)).astype(np.float16) if sc.height else None
    imgs = ImageSet(rng.integers(0, 256, (32, size, size, 3), dtype=np.uint8),
                    rng.integers(0, 12, (32, size, size)).astype(np.uint8), np.full(32, 50.0),
                    np.zeros(32, np.int64), np.full(12, 1000, np.int64), heights)
    data = ShardDataset(images=imgs, cfg=cfg, seed=0)
    net = BiSeNet(BiSeNetSpec(width=sc.width, detail=sc.detail, height=sc.height), aux_mode="train", seed=0)
    crit = SegmentationLoss()
    opt = torch.optim.AdamW(param_groups(net, sc.weight_decay), lr=1e-3)
    step_no = [0]

    def step(device="cpu") -> None:
        xb, yb = to_tensors(*data.batch(step_no[0], b), device)
        step_no[0] += 1
        main_, a16, a32 = net(xb, mode="train")
        loss = crit(main_, yb) + 0.4 * (crit(a16, yb) + crit(a32, yb))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    xb, _ = to_tensors(*data.batch(0, b), "cpu")

    def forward_only() -> None:
        with torch.inference_mode():
            net.eval()
            net(xb, mode="eval")
            net.train()

    t_aug = best_time(lambda: data.batch(step_no[0], b), repeat=3)
    t_fwd = best_time(forward_only, repeat=3)
    net.train()
    t_step = best_time(step, repeat=3)
    results.add(f"train step {b} x {size}x{size}, width {sc.width:g}, 2 threads", t_step,
                baseline="inference forward", baseline_seconds=t_fwd, memory_mib=peak_rss_mib(),
                note=f"{b / t_step:.1f} images/s (augmentation {t_aug * 1e3:.0f} ms of it); "
                     f"{sc.steps} steps = {sc.steps * t_step / 60:.0f} min")

    if torch.cuda.is_available():
        dev = torch.device("cuda")
        name = torch.cuda.get_device_name(0)
        gseg = BiSeNetSegmenter.from_model(model, device=dev)

        def gpu_seg() -> None:
            gseg.segment(frame)
            torch.cuda.synchronize()

        t_g = best_time(gpu_seg, repeat=5)
        torch.cuda.reset_peak_memory_stats()
        gpu_seg()
        results.add(f"segment 640x480 on {name}", t_g, baseline="CPU 2 threads", baseline_seconds=t_seg,
                    memory_mib=torch.cuda.max_memory_allocated() / 2**20, note=f"{1 / t_g:.0f} fps")
        net.to(dev)
        opt = torch.optim.AdamW(param_groups(net, sc.weight_decay), lr=1e-3)

        def gpu_step() -> None:
            step(dev)
            torch.cuda.synchronize()

        t0 = time.perf_counter()
        t_gs = best_time(gpu_step, repeat=5)
        results.add(f"train step {b} x {size}x{size} on {name}", t_gs, baseline="CPU 2 threads",
                    baseline_seconds=t_step, note=f"{b / t_gs:.0f} images/s (incl. CPU augmentation); "
                    f"measured in {time.perf_counter() - t0:.0f} s")
