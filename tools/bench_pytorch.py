#!/usr/bin/env python3
"""The same RelMobNet training step and batched inference as `relmobnet bench`, in PyTorch
on the CPU, for a side-by-side comparison (PyTorch optional for users).

    python3 tools/bench_pytorch.py [--height 270 --width 480 --batch 8 --steps 3] [--json] [--device cuda]

On the CPU: runs with 1 and 2 threads, NCHW and channels-last, and prints pairs/s for each
(--json: one JSON object with every configuration and the best NCHW and best overall
figures). Inference is timed twice: the model as trained (`inference`) and with every batch
norm folded into its convolution once (`inference_folded`, torch.fx's `fuse`), as a model
whose weights no longer change is run (and as `relmobnet bench` times its own). With --device cuda: NCHW and channels-last on the GPU, synchronised around the
timed steps.
"""

import argparse
import json
import resource
import time

import torch
import torch.fx.experimental.optimization as fx_optimization

from make_model_fixtures import RelMobNet, pose_loss


def bench(height, width, batch, steps, threads, channels_last, device="cpu"):
    if device == "cpu":
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = RelMobNet()
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    model = model.to(device=device, memory_format=fmt)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    x1 = torch.randn(batch, 3, height, width, device=device).to(memory_format=fmt)
    x2 = torch.randn(batch, 3, height, width, device=device).to(memory_format=fmt)
    t, q = torch.randn(batch, 3, device=device), torch.randn(batch, 4, device=device)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)

    def step():
        model.train()
        opt.zero_grad()
        th, qh, _ = model(x1, x2)
        pose_loss(th, qh, t, q).backward()
        opt.step()

    def infer():
        model.eval()
        with torch.no_grad():
            model(x1, x2)

    folded = None

    def infer_folded():
        nonlocal folded
        if folded is None:  # once: the weights do not change between inference batches
            folded = fx_optimization.fuse(model.eval())
        with torch.no_grad():
            folded(x1, x2)

    out = {}
    for name, fn in (("train", step), ("inference", infer), ("inference_folded", infer_folded)):
        fn()
        sync()
        start = time.perf_counter()
        for _ in range(steps):
            fn()
        sync()
        out[name] = batch * steps / (time.perf_counter() - start)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=270)
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    a = ap.parse_args()
    if a.device == "cuda" and not torch.cuda.is_available():
        raise SystemExit("error: --device cuda but torch sees no CUDA device")
    if not a.json:
        print(f"PyTorch {torch.__version__}, {a.height}x{a.width}, batch {a.batch} pairs, {a.device}")
    configs = {}
    for threads in ((1, 2) if a.device == "cpu" else (0,)):
        for cl in (False, True):
            r = bench(a.height, a.width, a.batch, a.steps, threads, cl, a.device)
            layout = "channels-last" if cl else "NCHW"
            name = f"{threads}t-{layout}" if a.device == "cpu" else f"cuda-{layout}"
            threads_text = f"{threads} thread(s)" if a.device == "cpu" else "cuda"
            configs[name] = r
            if not a.json:
                print(f"  {threads_text} {layout:<13} train {r['train']:.2f} pairs/s   inference {r['inference']:.2f} pairs/s"
                      f"   folded {r['inference_folded']:.2f} pairs/s")
    if a.json:
        best = lambda key, names: max(configs[n][key] for n in names)
        nchw = [n for n in configs if n.endswith("NCHW")]
        print(json.dumps({
            "torch": torch.__version__, "device": a.device,
            "cuda_device": torch.cuda.get_device_name(0) if a.device == "cuda" else None, "height": a.height, "width": a.width, "batch": a.batch,
            "configs": configs,
            "nchw_train": best("train", nchw), "nchw_inference": best("inference", nchw),
            "nchw_inference_folded": best("inference_folded", nchw),
            "best_train": best("train", configs),
            "best_inference": max(best("inference", configs), best("inference_folded", configs)),
            # Peak resident memory of the process over all four configurations (Linux: KiB).
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }))


if __name__ == "__main__":
    main()
