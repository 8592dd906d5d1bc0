#!/usr/bin/env python3
"""Mask AP at IoU 0.975 and 0.99 (COCO's 101-point AP per class, averaged over the
classes, as `toolchain eval --metric segm-ap`) of the rows of
`cargo run --release -p eval --example mask_quality -- DATA CHECKPOINT [SPLIT]`, under
each ranking of the masks: the network's confidence, times the edge support, times the
share of the outline at each other sharpness the rows hold, and the best ranking there
is (by the true IoU). The class is the
network's (every row's is right on the splits this was run on).

usage: rank_scores.py ROWS.txt
"""
import sys

import numpy as np


def rows_of(path):
    rows = []
    for line in open(path):
        t = line.split()
        if len(t) > 2 and t[1] == "iou":
            rows.append({t[i]: float(t[i + 1]) for i in range(1, len(t) - 1, 2)})
    return rows


def ap(rows, score, thr):
    per_class = []
    for c in sorted({r["class"] for r in rows}):
        rr = [r for r in rows if r["class"] == c]
        order = np.argsort([-score(r) for r in rr], kind="mergesort")
        tp = np.array([rr[i]["iou"] >= thr for i in order])
        ctp = np.cumsum(tp)
        prec = ctp / np.arange(1, len(tp) + 1)
        rec = ctp / len(rr)
        prec = np.maximum.accumulate(prec[::-1])[::-1]
        idx = np.searchsorted(rec, np.linspace(0, 1, 101), side="left")
        per_class.append(np.mean([prec[i] if i < len(prec) else 0.0 for i in idx]))
    return float(np.mean(per_class))


def main(path):
    rows = rows_of(path)
    rankings = {"network confidence": lambda r: r["score"], "x edge support": lambda r: r["score"] * r["support"]}
    for k in sorted(key for key in rows[0] if key.startswith("k")):
        rankings[f"x share over {k[1:]}"] = lambda r, k=k: r["score"] * r[k]
    rankings["by the true IoU"] = lambda r: r["iou"]
    print(f"{len(rows)} masks, {sum(r['iou'] < 0.975 for r in rows)} under IoU 0.975")
    for name, f in rankings.items():
        print(f"{name:22s} AP@0.975 {100 * ap(rows, f, 0.975):6.2f}  AP@0.99 {100 * ap(rows, f, 0.99):6.2f}")


if __name__ == "__main__":
    main(sys.argv[1])
