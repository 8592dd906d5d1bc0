#!/usr/bin/env python3
"""Recomputes `toolchain eval --metric segm-ap` with pycocotools' COCOeval from the
`--predictions-out` file, and checks the figures of the eval JSON.

usage: check_segm_ap.py DATASET_DIR SPLIT PREDICTIONS.json EVAL.json

- mask AP at IoU 0.975 and 0.99: COCOeval('segm') with iouThrs [0.975, 0.99];
- COCO's keypoint AP: COCOeval('keypoints') with kpt_oks_sigmas [0.05, 0.025] (the sigmas
  eval documents) and its default OKS thresholds 0.50:0.95.
Prints both sets of figures; exits non-zero when they differ by more than 1e-6. Only
images the eval scored (those in PREDICTIONS) are evaluated.
"""
import contextlib
import io
import json
import sys

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval


def ap(E, t):
    # precision[T, R, K, A, M]: area range 'all' (0), the largest maxDets (-1).
    p = E.eval["precision"][t, :, :, 0, -1]
    per_class = [p[:, k].mean() for k in range(p.shape[1]) if (p[:, k] > -1).all()]
    return float(np.mean(per_class)) if per_class else 0.0


def main(root, split, preds_path, eval_path):
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(f"{root}/annotations/{split}.json")
        dt = gt.loadRes(preds_path)
    ids = sorted({r["image_id"] for r in json.load(open(preds_path))})
    ours = json.load(open(eval_path))["by"]
    got = {}
    with contextlib.redirect_stdout(io.StringIO()):
        E = COCOeval(gt, dt, "segm")
        E.params.imgIds = ids
        E.params.iouThrs = np.array([0.975, 0.99])
        E.evaluate()
        E.accumulate()
    got["mask_ap_975"], got["mask_ap_99"] = ap(E, 0), ap(E, 1)
    with contextlib.redirect_stdout(io.StringIO()):
        K = COCOeval(gt, dt, "keypoints")
        K.params.imgIds = ids
        K.params.kpt_oks_sigmas = np.array(ours["oks_sigmas"])
        K.evaluate()
        K.accumulate()
    got["coco_kp_ap"] = float(np.mean([ap(K, t) for t in range(len(K.params.iouThrs))]))
    bad = False
    for k, v in got.items():
        ok = abs(v - ours[k]) <= 1e-6
        bad |= not ok
        print(f"{k:12} pycocotools {v:.6f}  eval {ours[k]:.6f}  {'ok' if ok else 'DIFFERS'}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    main(*sys.argv[1:])
