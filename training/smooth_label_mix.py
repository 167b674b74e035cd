"""SmoothLabelMix (the paper's training recipe; the authors' `feeders/feeder.py`
`smooth_label_with_kernel` and `utils/mixup_tools.py` `mixup_data`):

1. one-hot frame labels smoothed along T, per class, with a Gaussian (sigma 2, 13 taps) or a
   box filter, so a transition becomes an S-curve or a ramp instead of a step;
2. mixup within a batch: a random permutation, lambda ~ Beta(0.2, 0.2), inputs mixed as
   lambda x + (1 - lambda) x[perm] (motion only);
3. the loss lambda CE(out, y) + (1 - lambda) CE(out, y[perm]) with soft targets, frames
   labelled -1 left out of each term.

Edges and unlabelled frames: the authors convolve with zero padding, so the first and last
six frames of a window (and frames beside -1) sum to less than 1. By default we divide by the
filtered label mask instead (normalised convolution): every labelled frame's target sums to
1 and the interior is unchanged. `edge="zeros"` gives the authors' exact targets.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

KINDS = ("onehot", "box", "gaussian")


def smoothing_kernel(kind: str, sigma: float = 2.0, box_size: int = 5) -> torch.Tensor:
    """The 1-D filter: Gaussian with 2 ceil(3 sigma) + 1 taps (13 for sigma 2), normalised to
    sum 1; or `box_size` equal taps (the authors' "linear" kernel)."""
    if kind == "gaussian":
        size = int(2 * math.ceil(3 * sigma) + 1)
        x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
        k = torch.exp(-x ** 2 / (2 * sigma ** 2))
        return k / k.sum()
    if kind == "box":
        if box_size < 1 or box_size % 2 == 0:
            raise ValueError(f"box filter size must be odd and >= 1, got {box_size}")
        return torch.full((box_size,), 1.0 / box_size, dtype=torch.float64)
    raise ValueError(f"label smoothing {kind!r}: expected one of {KINDS}")


def smooth_labels(labels: torch.Tensor, classes: int, kind: str = "gaussian", sigma: float = 2.0,
                  box_size: int = 5, edge: str = "renormalise"):
    """labels (B, T) ints in -1..classes-1 -> (targets (B, classes, T) float32, mask (B, T) bool).

    Frames labelled -1 get mask False (and are ignored by the loss); "onehot" is no smoothing.
    """
    if labels.dim() != 2:
        raise ValueError(f"labels must be (B, T), got shape {tuple(labels.shape)}")
    lo, hi = int(labels.min()), int(labels.max())
    if lo < -1 or hi >= classes:
        raise ValueError(f"labels must be in -1..{classes - 1}, found {lo}..{hi}")
    if edge not in ("renormalise", "zeros"):
        raise ValueError(f"edge {edge!r}: expected 'renormalise' or 'zeros'")
    mask = labels >= 0
    onehot = F.one_hot(labels.clamp(min=0), classes).to(torch.float64).permute(0, 2, 1)
    onehot = onehot * mask[:, None, :]
    if kind == "onehot":
        return onehot.float(), mask
    k = smoothing_kernel(kind, sigma, box_size)
    pad = k.numel() // 2
    weight = k.view(1, 1, -1).expand(classes, 1, -1)
    smoothed = F.conv1d(onehot, weight, padding=pad, groups=classes)
    if edge == "renormalise":
        support = F.conv1d(mask[:, None, :].to(torch.float64), k.view(1, 1, -1), padding=pad)
        smoothed = smoothed / support.clamp(min=1e-12)
    return (smoothed * mask[:, None, :]).float(), mask


def mix_batch(motion: torch.Tensor, alpha: float = 0.2, rng: np.random.Generator | None = None,
              generator: torch.Generator | None = None):
    """Mixup within a batch: lam ~ Beta(alpha, alpha) (from `rng`), a random permutation (from
    `generator`), mixed = lam x + (1 - lam) x[perm]. Returns (mixed, lam, perm); the two loss
    terms use (targets, mask) and (targets[perm], mask[perm]). alpha <= 0: no mixing."""
    b = motion.shape[0]
    if alpha <= 0:
        return motion, 1.0, torch.arange(b)
    rng = rng if rng is not None else np.random.default_rng()
    lam = float(rng.beta(alpha, alpha))
    perm = torch.randperm(b, generator=generator)
    return lam * motion + (1 - lam) * motion[perm], lam, perm


def mixed_targets(targets, mask, lam, perm):
    """The soft labels the mixed inputs stand for: lam y + (1 - lam) y[perm], on frames
    labelled in both."""
    both = mask & mask[perm]
    return (lam * targets + (1 - lam) * targets[perm]) * both[:, None, :], both


def soft_cross_entropy(logits: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over masked frames of -sum_c target_c log softmax(logits)_c; logits/targets
    (B, C, T), mask (B, T). Zero when no frame is labelled."""
    logp = F.log_softmax(logits, dim=1)
    per_frame = -(targets * logp).sum(dim=1)
    n = mask.sum()
    if n == 0:
        return logits.sum() * 0.0
    return (per_frame * mask).sum() / n


def smooth_label_mix_loss(logits, targets, mask, lam, perm):
    """lam CE(y) + (1 - lam) CE(y[perm]), each over its own labelled frames."""
    loss = lam * soft_cross_entropy(logits, targets, mask)
    if lam < 1.0:
        loss = loss + (1 - lam) * soft_cross_entropy(logits, targets[perm], mask[perm])
    return loss
