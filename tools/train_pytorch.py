#!/usr/bin/env python3
"""The trainer's procedure in PyTorch on the same scene folder, to measure how many steps the
task needs from a random initialisation and to compare learning curves with `relmobnet train`.

    python3 tools/train_pytorch.py data/synth [--height 96 --batch 8 --steps 2000 --eval-every 100]

Same model (torchvision MobileNetV3-Large features, adaptive pooling, two heads), loss, Adam
lr 1e-3, RPNet's pair rule, heads started at the label means, two stages (unit translations,
then metric ones, the translation output rescaled between them), batch-norm statistics
recalibrated over the training set before each evaluation. Prints, every --eval-every steps,
the test medians next to the mean-pose baseline's (--json-out: the same as JSON lines).
"""

import argparse
import json
import random
import time

import numpy as np
import torch
from PIL import Image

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
        self.images = torch.stack([load_image(frames[f][0], height) for f in used])
        self.first = torch.tensor([slot[a] for a, _ in pairs])
        self.second = torch.tensor([slot[b] for _, b in pairs])
        rel = [relative(frames[a], frames[b]) for a, b in pairs]
        self.t = torch.tensor(np.array([t for t, _ in rel]), dtype=torch.float32)
        self.q = torch.tensor(np.array([q for _, q in rel]), dtype=torch.float32)
        self.unit_t = self.t / self.t.norm(dim=1, keepdim=True).clamp_min(1e-12)

    def __len__(self):
        return len(self.first)


def errors(t_hat, q_hat, t, q):
    q_hat = q_hat / q_hat.norm(dim=1, keepdim=True)
    dot = (q_hat * q).sum(1).abs().clamp(max=1.0)
    return (t_hat - t).norm(dim=1), torch.rad2deg(2 * torch.acos(dot))


def recalibrate(model, train, batch, pairs=None):
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.reset_running_stats()
            m.momentum = None
    model.train()
    with torch.no_grad():
        for s in range(0, min(len(train), pairs or len(train)), batch):
            i = slice(s, s + batch)
            model(train.images[train.first[i]], train.images[train.second[i]])
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.momentum = 0.01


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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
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
    ap.add_argument("--stage2-lr", type=float, help="Adam's learning rate in stage 2 (default 1e-3, the paper's)")
    ap.add_argument("--one-stage", action="store_true", help="the one-stage ablation: metric translations for --steps")
    ap.add_argument("--keep-heads", choices=("all", "rotation"), help="with --init of a full model: keep its heads "
                    "(all) or its rotation head only (the translation head starts new)")
    ap.add_argument("--init", help="start from this state_dict instead of random: a .pt (e.g. a pretraining --save) "
                    "or a .safetensors (a backbone file such as weights/relmobnet_backbone_*.safetensors: "
                    "features only, heads new)")
    ap.add_argument("--save", help="write the final state_dict here (.pt and .safetensors)")
    ap.add_argument("--json-out")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = random.Random(a.seed)
    train = Split(a.scene, "dataset_train.txt", a.height, a.train_pairs, rng, a.max_rotation_deg)
    test = Split(a.scene, "dataset_test.txt", a.height, a.test_pairs, rng, a.max_rotation_deg)
    base_t, base_q = errors(train.t.mean(0).expand_as(test.t), train.q.mean(0).expand_as(test.q), test.t, test.q)
    baseline = (base_t.median().item(), base_q.median().item())
    print(f"{len(train)} training pairs, {len(test)} test pairs; baseline {baseline[0]:.3f} m / {baseline[1]:.2f} deg")
    out = open(a.json_out, "w") if a.json_out else None

    model = RelMobNet()
    if a.init and a.init.endswith(".safetensors"):
        from safetensors.torch import load_file
        state = {k: v.float() for k, v in load_file(a.init).items()}
        missing, unexpected = model.load_state_dict(state, strict=False)
        assert not unexpected and all(not k.startswith("features.") for k in missing), (missing, unexpected)
    elif a.init:
        model.load_state_dict(torch.load(a.init))
    first_t = train.t if a.one_stage else train.unit_t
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
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(a.seed)
    start = time.time()
    stages = ((2, train.t),) if a.one_stage else ((1, train.unit_t), (2, train.t))[: a.stages]
    for stage, labels in stages:
        if stage == 2 and a.stage2_lr is not None:
            for g in opt.param_groups:
                g["lr"] = a.stage2_lr
        if stage == 2 and not a.one_stage:
            scale = train.t.norm(dim=1).mean() / train.unit_t.norm(dim=1).mean()
            with torch.no_grad():
                model.t_head[2].weight.mul_(scale)
                model.t_head[2].bias.mul_(scale)
        order = torch.empty(0, dtype=torch.long)
        running = []
        steps = a.stage2_steps if stage == 2 and a.stage2_steps is not None else a.steps
        for step in range(1, steps + 1):
            if len(order) < a.batch:
                order = torch.cat([order, torch.randperm(len(train), generator=gen)])
            i, order = order[: a.batch], order[a.batch :]
            model.train()
            opt.zero_grad()
            th, qh, _ = model(train.images[train.first[i]], train.images[train.second[i]])
            loss = pose_loss(th, qh, labels[i], train.q[i]) / a.batch
            loss.backward()
            opt.step()
            running.append(loss.item())
            if step % a.eval_every == 0:
                state = {k: v.clone() for k, v in model.state_dict().items()}
                recalibrate(model, train, a.batch, a.recalibrate_pairs)
                mt, mr = evaluate(model, test, a.batch) if stage == 2 else (float("nan"), evaluate(model, test, a.batch)[1])
                model.load_state_dict(state)
                row = {"stage": stage, "step": step, "train_loss": float(np.mean(running)), "median_t": mt,
                       "median_r_deg": mr, "baseline_t": baseline[0], "baseline_r_deg": baseline[1],
                       "seconds": time.time() - start}
                running = []
                print(json.dumps(row), flush=True)
                if out:
                    out.write(json.dumps(row) + "\n")
                    out.flush()
    if a.save:
        recalibrate(model, train, a.batch, a.recalibrate_pairs)
        torch.save(model.state_dict(), a.save)
        from safetensors.torch import save_file
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, a.save.rsplit(".", 1)[0] + ".safetensors")


if __name__ == "__main__":
    main()
