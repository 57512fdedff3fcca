#!/usr/bin/env python3
"""How the final head fit's settings move the test medians, on one backbone's frozen features.

    python3 tools/fit_study.py SCENE --backbone CKPT [--start CKPT --alpha 0.5] [--seeds 5]

The backbone is CKPT's (an engine or twin checkpoint, safetensors), or with --start and
--alpha the weight-space interpolation start + alpha·(CKPT − start) (WiSE-FT), with batch-norm
statistics recalibrated over 400 random training pairs as the recipe does. Every training
frame's and test frame's 960 features are computed once; then each fit variant (pair count,
how many frames those pairs span, steps, batch) fits new heads started at the label means,
once per seed, and prints the test medians as ratios to the mean-pose baseline. Fits cost
seconds, so the spread over fit seeds is measured, not guessed.
"""

import argparse
import random
import statistics

import torch

from head_fit import image_features
from make_model_fixtures import RelMobNet
from train_pytorch import Split, errors, recalibrate


def load(model, path):
    """A checkpoint's model tensors (a resume checkpoint's optimizer state left out)."""
    from safetensors.torch import load_file
    state = {k: v.float() for k, v in load_file(path).items() if not k.startswith("optimizer.")}
    missing, unexpected = model.load_state_dict(state, strict=False)
    assert not unexpected and all(not k.startswith("features.") for k in missing), (missing, unexpected)


def interpolated(start_path, end_path, alpha):
    """start + alpha·(end − start) over every backbone parameter (not the statistics)."""
    model = RelMobNet()
    load(model, end_path)
    if start_path:
        start = RelMobNet()
        load(start, start_path)
        s = dict(start.named_parameters())
        with torch.no_grad():
            for n, p in model.named_parameters():
                if n.startswith("features."):
                    p.copy_(s[n] + alpha * (p - s[n]))
    return model


def walk_subset(pool, frames_wanted, rng):
    """Indices of pool pairs whose frames lie in a random subset of walks holding about
    `frames_wanted` frames."""
    walk_of = [name.split("/")[-2] for name in pool.names]
    walks = sorted(set(walk_of))
    rng.shuffle(walks)
    per_walk = len(walk_of) / len(walks)
    keep = set(walks[: max(1, round(frames_wanted / per_walk))])
    return [k for k in range(len(pool)) if walk_of[pool.first[k]] in keep and walk_of[pool.second[k]] in keep]


def fit(model, feats, first, second, t, q, steps, batch, seed, warm_heads=None, lr=1e-3):
    """Heads fitted with Adam from `warm_heads` (a state dict) or new ones at the label means
    (as the recipe starts them)."""
    torch.manual_seed(seed)
    if warm_heads is not None:
        model.load_state_dict(warm_heads, strict=False)
    else:
        fresh = RelMobNet()
        model.t_head.load_state_dict(fresh.t_head.state_dict())
        model.q_head.load_state_dict(fresh.q_head.state_dict())
        with torch.no_grad():
            for head, mean in ((model.t_head, t.mean(0)), (model.q_head, q.mean(0))):
                head[2].weight.mul_(0.1)
                head[2].bias.copy_(mean)
    x_all = torch.cat([feats[first], feats[second]], dim=1)
    params = list(model.t_head.parameters()) + list(model.q_head.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    gen = torch.Generator().manual_seed(seed)
    order = torch.empty(0, dtype=torch.long)
    for _ in range(steps):
        if len(order) < batch:
            order = torch.cat([order, torch.randperm(len(x_all), generator=gen)])
        i, order = order[:batch], order[batch:]
        x = x_all[i]
        loss = (torch.linalg.vector_norm(model.t_head(x) - t[i], dim=1).sum()
                + torch.linalg.vector_norm(model.q_head(x) - q[i], dim=1).sum()) / len(i)
        opt.zero_grad()
        loss.backward()
        opt.step()


def test_medians(model, feats, test):
    with torch.no_grad():
        x = torch.cat([feats[test.first], feats[test.second]], dim=1)
        te, re = errors(model.t_head(x), model.q_head(x), test.t, test.q)
    return te.median().item(), re.median().item()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--backbone", required=True)
    ap.add_argument("--start", help="with --alpha: interpolate from this backbone (WiSE-FT)")
    ap.add_argument("--alpha", type=float, default=1.0)
    ap.add_argument("--recalibrate", action="store_true", help="recalibrate a checkpoint's statistics too")
    ap.add_argument("--recalibrate-pairs", type=int, default=400)
    ap.add_argument("--recalibrate-seed", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--variants", default="4000:all:500:256,4000:1600:500:256,4000:1000:500:256,"
                    "2000:all:500:256,28800:all:500:256,28800:all:2000:256,4000:all:2000:256,4000:all:250:256")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    rng = random.Random(1)
    pool = Split([a.scene], "dataset_train.txt", a.height, 10**6, rng)
    test = Split([a.scene], "dataset_test.txt", a.height, 500, rng)
    model = interpolated(a.start, a.backbone, a.alpha)
    if a.start or a.recalibrate:
        recalibrate(model, pool, 8, a.recalibrate_pairs, a.recalibrate_seed)
    feats, test_feats = image_features(model, pool.images), image_features(model, test.images)
    own = test_medians(model, test_feats, test)
    heads = {k: v.clone() for k, v in model.state_dict().items() if "_head." in k}
    bt, bq = errors(pool.t.mean(0).expand_as(test.t), pool.q.mean(0).expand_as(test.q), test.t, test.q)
    base = (bt.median().item(), bq.median().item())
    print(f"{len(pool)} training pairs over {len(pool.images)} frames; {len(test)} test pairs; "
          f"baseline {base[0]:.3f} m / {base[1]:.2f} deg; the checkpoint's own heads: "
          f"{own[0] / base[0]:.3f} / {own[1] / base[1]:.3f}")
    print("| pairs | frames | steps × batch | t ratio per seed | mean t (sd) | R ratio per seed | mean R (sd) |")
    print("|---:|---:|---|---|---:|---|---:|")
    for spec in a.variants.split(","):
        n, frames, steps, batch, *rest = spec.split(":")
        warm = heads if "warm" in rest else None
        lr = float(next((r[2:] for r in rest if r.startswith("lr")), "1e-3"))
        ts, rs, spans = [], [], []
        for seed in range(1, a.seeds + 1):
            pick_rng = random.Random(seed)
            idx = list(range(len(pool))) if frames == "all" else walk_subset(pool, int(frames), pick_rng)
            pick_rng.shuffle(idx)
            idx = torch.tensor(idx[: int(n)])
            spans.append(len(set(pool.first[idx].tolist()) | set(pool.second[idx].tolist())))
            fit(model, feats, pool.first[idx], pool.second[idx], pool.t[idx], pool.q[idx], int(steps), int(batch), seed, warm, lr)
            mt, mr = test_medians(model, test_feats, test)
            ts.append(mt / base[0])
            rs.append(mr / base[1])
        sd = lambda v: statistics.stdev(v) if len(v) > 1 else 0.0
        print(f"| {len(idx)}{' (warm)' if warm else ''}{f' lr {lr:g}' if lr != 1e-3 else ''} | {statistics.mean(spans):.0f} | {steps} × {batch} | {' / '.join(f'{v:.2f}' for v in ts)} "
              f"| {statistics.mean(ts):.3f} ({sd(ts):.3f}) | {' / '.join(f'{v:.2f}' for v in rs)} "
              f"| {statistics.mean(rs):.3f} ({sd(rs):.3f}) |", flush=True)


if __name__ == "__main__":
    main()
