#!/usr/bin/env python3
"""The trainer's procedure in PyTorch on the same scene folder, to measure how many steps the
task needs from a random initialisation and to compare learning curves with `relmobnet train`.

    python3 tools/train_pytorch.py data/synth [--height 96 --batch 8 --steps 2000 --eval-every 100]

Same model (torchvision MobileNetV3-Large features, adaptive pooling, two heads), loss, Adam
lr 1e-3, RPNet's pair rule, heads started at the label means, two stages (unit translations,
then metric ones, the translation output rescaled between them), batch-norm statistics
recalibrated over the training set before each evaluation. Prints, every --eval-every steps,
the test medians next to the mean-pose baseline's (--json-out: the same as JSON lines).

The fine-tuning levers of docs/TRAINING.md (each off by default, which is the paper's
procedure): heads fitted on frozen features before each stage and at the end (--head-fit,
tools/head_fit.py), the translation head refitted to the metric labels at the stage switch
instead of rescaled (--switch refit), a lower backbone rate (--backbone-lr-scale), frozen
early blocks (--freeze-blocks), a rotation head that keeps its fitted weights through the
fine-tuning (--fixed-rotation-head), a penalty toward the starting backbone (--l2sp), a warm-up
at each stage start (--warmup), Adam's moments reset or kept at the switch (--adam).
"""

import argparse
import json
import random
import sys
import time

import numpy as np
import torch
from PIL import Image

from head_fit import fit_heads
from make_model_fixtures import RelMobNet, pose_loss
from relative_labels import quat_mul, quat_to_matrix

MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def read_labels(path):
    frames = []
    for line in open(path).read().splitlines()[3:]:
        f = line.split()
        if len(f) == 8:
            frames.append((f[0], np.array(list(map(float, f[1:4]))), np.array(list(map(float, f[4:8])))))
    return frames


def rpnet_pairs(frames, rng, partners=8, min_gap=6, max_gap=20):
    by_seq = {}
    for i, (name, _, _) in enumerate(frames):
        by_seq.setdefault(name.split("/")[0], []).append(i)
    pairs = []
    for idx in by_seq.values():
        idx.sort(key=lambda i: frames[i][0])
        for pos, i in enumerate(idx):
            cand = [p for g in range(min_gap, max_gap + 1) for p in (pos - g, pos + g) if 0 <= p < len(idx)]
            rng.shuffle(cand)
            pairs += [(i, idx[p]) for p in cand[:partners]]
    return pairs


def relative(f1, f2):
    (_, c1, q1), (_, c2, q2) = f1, f2
    q1, q2 = q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2)
    q = quat_mul(q2, np.array([q1[0], -q1[1], -q1[2], -q1[3]]))
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return quat_to_matrix(q2) @ (c1 - c2), q


def load_image(path, height):
    im = Image.open(path).convert("RGB")
    w = round(im.width * height / im.height)
    a = np.asarray(im.resize((w, height), Image.BILINEAR), dtype=np.float32) / 255.0
    return torch.from_numpy(((a - MEAN) / STD).transpose(2, 0, 1).copy())


def rotation_deg(f1, f2):
    return float(np.degrees(2 * np.arccos(min(1.0, abs(relative(f1, f2)[1][0])))))


class Split:
    def __init__(self, roots, labels, height, max_pairs, rng, max_rotation_deg=None):
        # Several scene folders: their frames side by side, sequences kept apart by folder.
        frames, pairs = [], []
        for k, root in enumerate(roots):
            own = read_labels(f"{root}/{labels}")
            pairs += [(a + len(frames), b + len(frames)) for a, b in rpnet_pairs(own, rng)]
            frames += [(f"{root}/{name}", c, q) for name, c, q in own]
        if max_rotation_deg is not None:
            pairs = [p for p in pairs if rotation_deg(frames[p[0]], frames[p[1]]) < max_rotation_deg]
        rng.shuffle(pairs)
        pairs = pairs[:max_pairs]
        used = sorted({i for p in pairs for i in p})
        slot = {f: k for k, f in enumerate(used)}
        self.names = [frames[f][0] for f in used]
        self.images = torch.stack([load_image(frames[f][0], height) for f in used])
        self.first = torch.tensor([slot[a] for a, _ in pairs])
        self.second = torch.tensor([slot[b] for _, b in pairs])
        rel = [relative(frames[a], frames[b]) for a, b in pairs]
        self.t = torch.tensor(np.array([t for t, _ in rel]), dtype=torch.float32)
        self.q = torch.tensor(np.array([q for _, q in rel]), dtype=torch.float32)
        self.unit_t = self.t / self.t.norm(dim=1, keepdim=True).clamp_min(1e-12)

    def __len__(self):
        return len(self.first)

    def head(self, n):
        """The first n pairs (a random sample: the pairs are shuffled), sharing the images."""
        part = object.__new__(Split)
        part.images = self.images
        for k in ("first", "second", "t", "q", "unit_t"):
            setattr(part, k, getattr(self, k)[:n])
        return part


def errors(t_hat, q_hat, t, q):
    q_hat = q_hat / q_hat.norm(dim=1, keepdim=True)
    dot = (q_hat * q).sum(1).abs().clamp(max=1.0)
    return (t_hat - t).norm(dim=1), torch.rad2deg(2 * torch.acos(dot))


def recalibrate(model, train, batch, pairs=None, seed=0):
    """Batch-norm statistics as a cumulative average over `pairs` training pairs drawn
    uniformly at random (seeded), in mixed batches."""
    fixed = fixed_modules(model)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d) and m not in fixed:
            m.reset_running_stats()
            m.momentum = None
    train_mode(model)
    pick = torch.randperm(len(train), generator=torch.Generator().manual_seed(seed))[: pairs or len(train)]
    with torch.no_grad():
        for s in range(0, len(pick), batch):
            i = pick[s : s + batch]
            model(train.images[train.first[i]], train.images[train.second[i]])
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d) and m not in fixed:
            m.momentum = 0.01
    # Frozen blocks normalised by fixed statistics keep the ones this first sample gave them.
    model.fixed_blocks = getattr(model, "eval_frozen_blocks", 0)


def fixed_modules(model):
    """The batch norms of the frozen blocks once their statistics are fixed (--frozen-bn fixed)."""
    return {m for k in range(getattr(model, "fixed_blocks", 0)) for m in model.features[k].modules()}


def train_mode(model):
    """Training mode, but the frozen blocks with fixed statistics normalise by them: their outputs
    then depend on the image alone (what makes them cacheable)."""
    model.train()
    for k in range(getattr(model, "fixed_blocks", 0)):
        model.features[k].eval()


def evaluate(model, test, batch):
    model.eval()
    te, re = [], []
    with torch.no_grad():
        for s in range(0, len(test), batch):
            i = slice(s, s + batch)
            th, qh, _ = model(test.images[test.first[i]], test.images[test.second[i]])
            a, b = errors(th, qh, test.t[i], test.q[i])
            te.append(a)
            re.append(b)
    return torch.cat(te).median().item(), torch.cat(re).median().item()


def add_arguments(ap):
    ap.add_argument("scene", nargs="+", help="one or more scene folders (trained on together)")
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2000, help="steps of each stage")
    ap.add_argument("--stage2-steps", type=int, help="steps of stage 2 (default: --steps)")
    ap.add_argument("--eval-every", type=int, default=100)
    ap.add_argument("--train-pairs", type=int, default=300)
    ap.add_argument("--test-pairs", type=int, default=100)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--max-rotation-deg", type=float, help="keep only pairs turning less than this")
    ap.add_argument("--recalibrate-pairs", type=int, help="batch-norm statistics over this many training pairs (all)")
    ap.add_argument("--stages", type=int, default=2, choices=(1, 2), help="1: stage 1 (unit t) only")
    ap.add_argument("--lr", type=float, default=1e-3, help="Adam's learning rate of the heads (and backbone)")
    ap.add_argument("--stage2-lr", type=float, help="Adam's learning rate in stage 2 (default --lr, the paper's)")
    ap.add_argument("--backbone-lr-scale", type=float, default=1.0, help="the backbone's rate as a share of the heads'")
    ap.add_argument("--stage2-backbone-lr-scale", type=float, help="the backbone's share of the heads' rate in "
                    "stage 2 (default --backbone-lr-scale)")
    ap.add_argument("--wise", help="before the final head fit, move the backbone back toward its start: "
                    "w0 + ALPHA·(w - w0) (weight-space ensembling, WiSE-FT: Wortsman et al., CVPR 2022); a "
                    "comma-separated list fits and reports each ALPHA from the same fine-tuned model")
    ap.add_argument("--freeze-blocks", type=int, default=0, help="features[0..K] take no steps (their batch norms "
                    "still normalise by batch statistics in training)")
    ap.add_argument("--frozen-bn", choices=("batch", "fixed"), default="batch", help="the frozen blocks' batch "
                    "norms in training: batch statistics, or the statistics of the first recalibration, kept")
    ap.add_argument("--fixed-rotation-head", action="store_true", help="the rotation head takes no fine-tuning "
                    "step (the head fits still fit it): its fitted readout stays fixed while the backbone moves, so "
                    "the rotation term pulls the features back toward what it reads")
    ap.add_argument("--l2sp", type=float, default=0.0, help="weight of the penalty (alpha/2)·||w - w0||² toward the "
                    "starting backbone (L2-SP: Li et al., ICML 2018), summed over the backbone's weights")
    ap.add_argument("--warmup", type=int, default=0, help="steps of linear learning-rate warm-up at each stage start")
    ap.add_argument("--adam", choices=("reset", "keep"), default="reset", help="Adam's moments at the stage switch")
    ap.add_argument("--head-fit", choices=("none", "before", "after", "both", "first+after"), default="none",
                    help="fit the heads on frozen features before each stage, after the last one, both, or "
                    "before the first stage and after the last")
    ap.add_argument("--head-fit-pairs", type=int, default=4000, help="training pairs the head fits use")
    ap.add_argument("--head-fit-steps", type=int, default=2000, help="Adam steps of each head fit")
    ap.add_argument("--head-fit-batch", type=int, default=64)
    ap.add_argument("--final-fit-pairs", type=int, help="training pairs the fit on the final features uses "
                    "(default --head-fit-pairs; 0: every training pair)")
    ap.add_argument("--final-fit-steps", type=int, help="Adam steps of the fit on the final features (default "
                    "--head-fit-steps)")
    ap.add_argument("--final-fit-lr", type=float, help="Adam's rate in the fit on the final features (default --lr)")
    ap.add_argument("--switch", choices=("rescale", "refit"), default="rescale", help="at the stage switch: rescale "
                    "the translation head (the paper's procedure here) or refit it to the metric labels on frozen features")
    ap.add_argument("--one-stage", action="store_true", help="the one-stage ablation: metric translations for --steps")
    ap.add_argument("--keep-heads", choices=("all", "rotation"), help="with --init of a full model: keep its heads "
                    "(all) or its rotation head only (the translation head starts new)")
    ap.add_argument("--init", help="start from this state_dict instead of random: a .pt (e.g. a pretraining --save) "
                    "or a .safetensors (a backbone file such as weights/relmobnet_backbone_*.safetensors: "
                    "features only, heads new)")
    ap.add_argument("--grad-norms", help="write each step's gradient norm reaching the backbone (and the heads) "
                    "to this JSON-lines file")
    ap.add_argument("--save", help="write the final state_dict here (.pt and .safetensors)")
    ap.add_argument("--json-out")


def load_init(model, path):
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file
        state = {k: v.float() for k, v in load_file(path).items()}
        missing, unexpected = model.load_state_dict(state, strict=False)
        assert not unexpected and all(not k.startswith("features.") for k in missing), (missing, unexpected)
    else:
        model.load_state_dict(torch.load(path))


def start_heads(model, a, train, first_t):
    with torch.no_grad():
        for head, mean, kept in ((model.t_head, first_t.mean(0), a.keep_heads == "all"),
                                 (model.q_head, train.q.mean(0), a.keep_heads is not None)):
            if not kept:
                if a.init and a.keep_heads:
                    fresh = RelMobNet()
                    head.load_state_dict((fresh.t_head if head is model.t_head else fresh.q_head).state_dict())
                head[2].weight.mul_(0.1)
                head[2].bias.copy_(mean)
        if a.keep_heads == "all" and not a.one_stage:
            # A pretrained metric translation head, rescaled to the unit labels of stage 1
            # (as between the stages).
            back = 1.0 / train.t.norm(dim=1).mean()
            model.t_head[2].weight.mul_(back)
            model.t_head[2].bias.mul_(back)


def optimizer(model, a, lr, scale=None):
    frozen = {f"features.{k}." for k in range(a.freeze_blocks)}
    backbone = [p for n, p in model.named_parameters()
                if n.startswith("features.") and not any(n.startswith(f) for f in frozen)]
    for n, p in model.named_parameters():
        p.requires_grad_(not any(n.startswith(f) for f in frozen))
    heads = [p for n, p in model.named_parameters()
             if not n.startswith("features.") and not (a.fixed_rotation_head and n.startswith("q_head."))]
    scale = a.backbone_lr_scale if scale is None else scale
    groups = [{"params": heads, "lr": lr, "base": lr},
              {"params": backbone, "lr": lr * scale, "base": lr * scale}]
    return torch.optim.Adam(groups, lr=lr)


def set_stage_lr(opt, a, lr, scale):
    opt.param_groups[0]["base"] = lr
    opt.param_groups[1]["base"] = lr * scale


def warm(opt, a, step):
    f = min(1.0, step / a.warmup) if a.warmup else 1.0
    for g in opt.param_groups:
        g["lr"] = g["base"] * f


def l2sp_penalty(model, start):
    return sum(((p - start[n]) ** 2).sum() for n, p in model.named_parameters() if n in start and p.requires_grad)


class Reporter:
    def __init__(self, a, train, test, baseline):
        self.a, self.train, self.test, self.baseline = a, train, test, baseline
        self.out = open(a.json_out, "w") if a.json_out else None
        self.start = time.time()
        self.wise = None  # the WiSE-FT alpha of the rows being reported
        if self.out:
            # The run's own record of how it was made (weights/export_backbone.py reads it).
            self.out.write(json.dumps({"phase": "config", "argv": sys.argv[1:], "args": vars(a),
                                       "train_pairs": len(train), "test_pairs": len(test),
                                       "baseline_t": baseline[0], "baseline_r_deg": baseline[1]}) + "\n")

    def __call__(self, model, stage, step, running, phase="train"):
        """Evaluates on statistics recalibrated over training pairs; the model's own state
        (running statistics) is restored afterwards."""
        a = self.a
        state = {k: v.clone() for k, v in model.state_dict().items()}
        recalibrate(model, self.train, a.batch, a.recalibrate_pairs, a.seed)
        mt, mr = evaluate(model, self.test, a.batch)
        if stage == 1:
            mt = float("nan")
        model.load_state_dict(state)
        row = {"stage": stage, "step": step, "phase": phase,
               "train_loss": float(np.mean(running)) if running else float("nan"), "median_t": mt,
               "median_r_deg": mr, "baseline_t": self.baseline[0], "baseline_r_deg": self.baseline[1],
               "t_ratio": mt / self.baseline[0], "r_ratio": mr / self.baseline[1], "seconds": time.time() - self.start}
        if self.wise is not None:
            row["wise"] = self.wise
        print(json.dumps(row), flush=True)
        if self.out:
            self.out.write(json.dumps(row) + "\n")
            self.out.flush()


def head_fit(model, a, train, fit_set, labels, heads=("t", "q"), steps=None, lr=None):
    """Fits heads on the features under the statistics the evaluation uses (recalibrated over
    the training pairs, the same sample)."""
    recalibrate(model, train, a.batch, a.recalibrate_pairs, a.seed)
    return fit_heads(model, fit_set, labels, steps or a.head_fit_steps, a.head_fit_batch, lr or a.lr, heads, a.seed)


def final_head_fit(model, a, train, fit_set, stages, report):
    if a.head_fit in ("after", "both", "first+after"):
        last_labels = fit_set.t if stages[-1][0] == 2 else fit_set.unit_t
        loss = head_fit(model, a, train, fit_set, last_labels, steps=a.final_fit_steps, lr=a.final_fit_lr)
        print(f"final: heads fitted on the final frozen features (loss {loss:.4f})")
        report(model, stages[-1][0], 0, [], "final-head-fit")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = random.Random(a.seed)
    final_pairs = a.head_fit_pairs if a.final_fit_pairs is None else (a.final_fit_pairs or 10**9)
    fits = a.head_fit != "none" or a.switch == "refit"
    fit_pairs = max(a.train_pairs, a.head_fit_pairs, final_pairs) if fits else a.train_pairs
    pool = Split(a.scene, "dataset_train.txt", a.height, fit_pairs, rng, a.max_rotation_deg)
    test = Split(a.scene, "dataset_test.txt", a.height, a.test_pairs, rng, a.max_rotation_deg)
    train = pool.head(a.train_pairs)
    fit_set = pool.head(a.head_fit_pairs)
    final_fit_set = pool.head(final_pairs)
    base_t, base_q = errors(train.t.mean(0).expand_as(test.t), train.q.mean(0).expand_as(test.q), test.t, test.q)
    baseline = (base_t.median().item(), base_q.median().item())
    print(f"{len(train)} training pairs ({len(fit_set)} for head fits), {len(test)} test pairs; "
          f"baseline {baseline[0]:.3f} m / {baseline[1]:.2f} deg")
    report = Reporter(a, train, test, baseline)

    model = RelMobNet()
    model.eval_frozen_blocks = a.freeze_blocks if a.frozen_bn == "fixed" else 0
    if a.init:
        load_init(model, a.init)
    first_t = train.t if a.one_stage else train.unit_t
    start_heads(model, a, train, first_t)
    start = {n: p.detach().clone() for n, p in model.named_parameters() if n.startswith("features.")}
    opt = optimizer(model, a, a.lr)
    gen = torch.Generator().manual_seed(a.seed)
    grad_log = open(a.grad_norms, "w") if a.grad_norms else None
    stages = ((2, train.t),) if a.one_stage else ((1, train.unit_t), (2, train.t))[: a.stages]
    for si, (stage, labels) in enumerate(stages):
        fit_labels = fit_set.t if stage == 2 else fit_set.unit_t
        if si > 0:
            if a.switch == "refit":
                loss = head_fit(model, a, train, fit_set, fit_labels, heads=("t",))
                print(f"stage {stage}: translation head refitted to the metric labels (loss {loss:.4f})")
            else:
                scale = train.t.norm(dim=1).mean() / train.unit_t.norm(dim=1).mean()
                with torch.no_grad():
                    model.t_head[2].weight.mul_(scale)
                    model.t_head[2].bias.mul_(scale)
            lr = a.stage2_lr if a.stage2_lr is not None else a.lr
            scale = a.stage2_backbone_lr_scale if a.stage2_backbone_lr_scale is not None else a.backbone_lr_scale
            if a.adam == "reset":
                opt = optimizer(model, a, lr, scale)
            set_stage_lr(opt, a, lr, scale)
        if a.head_fit in ("before", "both") or (a.head_fit == "first+after" and si == 0):
            loss = head_fit(model, a, train, fit_set, fit_labels)
            print(f"stage {stage}: heads fitted on frozen features (loss {loss:.4f})")
            report(model, stage, 0, [], "head-fit")
        order = torch.empty(0, dtype=torch.long)
        running = []
        steps = a.stage2_steps if stage == 2 and a.stage2_steps is not None else a.steps
        for step in range(1, steps + 1):
            if len(order) < a.batch:
                order = torch.cat([order, torch.randperm(len(train), generator=gen)])
            i, order = order[: a.batch], order[a.batch :]
            warm(opt, a, step)
            train_mode(model)
            # The model's, not the optimizer's: a head kept out of the optimizer (--fixed-rotation-head)
            # must not carry its gradients from step to step either.
            model.zero_grad()
            th, qh, _ = model(train.images[train.first[i]], train.images[train.second[i]])
            loss = pose_loss(th, qh, labels[i], train.q[i]) / a.batch
            total = loss + 0.5 * a.l2sp * l2sp_penalty(model, start) if a.l2sp else loss
            total.backward()
            if grad_log:
                norm = lambda pre: float(torch.sqrt(sum((p.grad ** 2).sum() for n, p in model.named_parameters()
                                                        if n.startswith(pre) and p.grad is not None)))
                grad_log.write(json.dumps({"stage": stage, "step": step, "backbone": norm("features."),
                                           "t_head": norm("t_head."), "q_head": norm("q_head."),
                                           "loss": loss.item()}) + "\n")
            opt.step()
            running.append(loss.item())
            if step % a.eval_every == 0 or step == steps:
                report(model, stage, step, running)
                running = []
    fine_tuned = {k: v.clone() for k, v in model.state_dict().items()}
    for alpha in [float(v) for v in a.wise.split(",")] if a.wise else [None]:
        model.load_state_dict(fine_tuned)
        if alpha is not None:
            with torch.no_grad():
                for n, p in model.named_parameters():
                    if n in start:
                        p.copy_(start[n] + alpha * (p - start[n]))
            report.wise = alpha
            report(model, stages[-1][0], 0, [], "wise")
        final_head_fit(model, a, train, final_fit_set, stages, report)
    if a.save:
        recalibrate(model, train, a.batch, a.recalibrate_pairs, a.seed)
        torch.save(model.state_dict(), a.save)
        from safetensors.torch import save_file
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, a.save.rsplit(".", 1)[0] + ".safetensors")


if __name__ == "__main__":
    main()
