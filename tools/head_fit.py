"""Heads fitted on frozen features (linear probing, the LP of LP-FT: Kumar et al., ICLR 2022),
for tools/train_pytorch.py: the backbone runs once over every image of a pair set in
evaluation mode (its current, recalibrated statistics), the 960 pooled features per image are
cached, and the two heads are fitted with Adam on the cached 1 920-feature pairs under the
paper's loss. Thousands of head steps cost seconds, on far more pairs than fine-tuning sees.
"""

import torch


def image_features(model, images, batch=64):
    """[N, 960] pooled backbone features of every image, in evaluation mode."""
    model.eval()
    out = []
    with torch.no_grad():
        for s in range(0, len(images), batch):
            out.append(model.pool(model.features(images[s : s + batch])).flatten(1))
    return torch.cat(out)


def fit_heads(model, split, t_labels, steps, batch=64, lr=1e-3, heads=("t", "q"), seed=0):
    """Fits the named heads (t, q or both) on `split`'s cached pair features, from their
    current weights, with a fresh Adam; the backbone is untouched. Returns the last 50 steps'
    mean loss per pair."""
    f = image_features(model, split.images)
    pairs = torch.cat([f[split.first], f[split.second]], dim=1)
    params = [p for name in heads for p in (model.t_head if name == "t" else model.q_head).parameters()]
    opt = torch.optim.Adam(params, lr=lr)
    gen = torch.Generator().manual_seed(seed)
    order = torch.empty(0, dtype=torch.long)
    tail = []
    for _ in range(steps):
        if len(order) < batch:
            order = torch.cat([order, torch.randperm(len(pairs), generator=gen)])
        i, order = order[:batch], order[batch:]
        x = pairs[i]
        t_loss = torch.linalg.vector_norm(model.t_head(x) - t_labels[i], dim=1).sum() if "t" in heads else 0.0
        q_loss = torch.linalg.vector_norm(model.q_head(x) - split.q[i], dim=1).sum() if "q" in heads else 0.0
        loss = (t_loss + q_loss) / len(i)
        opt.zero_grad()
        loss.backward()
        opt.step()
        tail = (tail + [loss.item()])[-50:]
    return sum(tail) / max(len(tail), 1)
