"""Segmentation metrics, the project's standard definitions (the runtime's `mmgcn eval`,
standard variant): MS-TCN's segmental F1@k with tp/fp/fn summed over sequences, its edit score,
and framewise accuracy; frames whose truth is -1 form no segment and are not scored."""

from __future__ import annotations

import numpy as np

OVERLAPS = (0.1, 0.25, 0.5)


def segments(labels, background=(-1,)):
    """Runs of equal labels as (label, start, end) with exclusive ends, background runs left out."""
    out = []
    start = 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            if labels[start] not in background:
                out.append((int(labels[start]), start, i))
            start = i
    return out


def segment_counts(pred, truth, overlap, background=(-1,)):
    p, g = segments(pred, background), segments(truth, background)
    hit = [False] * len(g)
    tp = fp = 0
    for lp, sp, ep in p:
        best, best_iou = -1, -np.inf
        for j, (lg, sg, eg) in enumerate(g):
            inter = min(ep, eg) - max(sp, sg)
            union = max(ep, eg) - min(sp, sg)
            iou = inter / union * (lp == lg)
            if iou > best_iou:
                best, best_iou = j, iou
        if best >= 0 and best_iou >= overlap and not hit[best]:
            tp += 1
            hit[best] = True
        else:
            fp += 1
    return tp, fp, len(g) - sum(hit)


def f1_from_counts(tp, fp, fn):
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return 100.0 * 2 * p * r / (p + r) if p + r else 0.0


def edit_score(pred, truth, background=(-1,)):
    a = [s[0] for s in segments(pred, background)]
    b = [s[0] for s in segments(truth, background)]
    if not a and not b:
        return 100.0
    d = np.zeros((len(a) + 1, len(b) + 1))
    d[:, 0] = np.arange(len(a) + 1)
    d[0, :] = np.arange(len(b) + 1)
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            d[i, j] = min(d[i - 1, j] + 1, d[i, j - 1] + 1, d[i - 1, j - 1] + (a[i - 1] != b[j - 1]))
    return (1 - d[-1, -1] / max(len(a), len(b))) * 100.0


def f1_macro(truth, pred):
    """Framewise F1 averaged over the classes present in truth or prediction (sklearn's
    macro average, zero division counted as 0), in percent."""
    classes = np.union1d(truth, pred)
    if classes.size == 0:
        return float("nan")
    scores = []
    for c in classes:
        tp = np.sum((pred == c) & (truth == c))
        fp = np.sum((pred == c) & (truth != c))
        fn = np.sum((pred != c) & (truth == c))
        scores.append(2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 0.0)
    return 100.0 * float(np.mean(scores))


def report(pairs):
    """pairs: [(truth, pred)] -> accuracy, F1@{10,25,50}, edit, in percent."""
    truth = np.concatenate([np.asarray(t) for t, _ in pairs])
    pred = np.concatenate([np.asarray(p) for _, p in pairs])
    labelled = truth >= 0
    hits = pred[labelled] == truth[labelled]
    out = {"sequences": len(pairs), "frames": int(labelled.sum()),
           "accuracy": 100.0 * float(hits.mean()) if hits.size else float("nan")}
    out["f1_macro"] = f1_macro(truth[labelled], pred[labelled])
    for k in OVERLAPS:
        tp = fp = fn = 0
        for t, p in pairs:
            a, b, c = segment_counts(list(p), list(t), k)
            tp, fp, fn = tp + a, fp + b, fn + c
        out[f"f1@{int(k * 100)}"] = f1_from_counts(tp, fp, fn)
    out["edit"] = float(np.mean([edit_score(list(p), list(t)) for t, p in pairs]))
    return out
