#!/usr/bin/env python3
"""Loads a gen-soles dataset's COCO files with pycocotools and checks them against the
full-mask PNGs and the truth files: the test suite runs this (tests/gen_soles.rs).

usage: check_coco.py DATASET_DIR
Exits non-zero, naming the file and the problem, on the first disagreement.
"""
import json
import sys
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO


def fail(msg):
    print(f"check_coco: {msg}", file=sys.stderr)
    sys.exit(1)


def read_png_grey(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("L"))


def main(root):
    root = Path(root)
    manifest = json.loads((root / "dataset.json").read_text())
    total = 0
    for split in manifest["splits"]:
        name = split["split"]
        ann_file = root / "annotations" / f"{name}.json"
        coco = COCO(str(ann_file))
        img_ids = coco.getImgIds()
        if len(img_ids) != split["images"]:
            fail(f"{ann_file}: {len(img_ids)} images, manifest says {split['images']}")
        cats = coco.loadCats(coco.getCatIds())
        for c in cats:
            if c["keypoints"] != ["center", "tip"]:
                fail(f"{ann_file}: category {c['name']} keypoints {c['keypoints']}")
        for img in coco.loadImgs(img_ids):
            anns = coco.loadAnns(coco.getAnnIds(imgIds=[img["id"]]))
            if len(anns) != 1:
                fail(f"{ann_file}: image {img['id']} has {len(anns)} annotations")
            ann = anns[0]
            if not isinstance(ann["segmentation"]["counts"], str) or ann["iscrowd"] != 0:
                fail(f"{ann_file}: annotation {ann['id']} is not compressed RLE with iscrowd 0")
            m = coco.annToMask(ann)
            if m.shape != (img["height"], img["width"]):
                fail(f"{ann_file}: mask shape {m.shape}")
            rle = ann["segmentation"]
            if int(mask_utils.area(rle)) != int(ann["area"]) or int(m.sum()) != int(ann["area"]):
                fail(f"{ann_file}: annotation {ann['id']} area {ann['area']} vs mask {m.sum()}")
            if not np.allclose(mask_utils.toBbox(rle), ann["bbox"]):
                fail(f"{ann_file}: annotation {ann['id']} bbox {ann['bbox']} vs {mask_utils.toBbox(rle)}")
            truth = json.loads((root / "truth" / name / f"{img['id']:06d}.json").read_text())
            full = read_png_grey(root / truth["full_mask"]) > 127
            # The visible mask is the full one with the clamp discs cut out.
            yy, xx = np.mgrid[0 : img["height"], 0 : img["width"]]
            visible = full.copy()
            for k in truth["clamps"]:
                (cx, cy), r = k["center_px"], k["r_px"]
                visible &= (xx - cx) ** 2 + (yy - cy) ** 2 > r * r + 1e-6
            diff = int(np.sum(visible != m.astype(bool)))
            # Clamp radii are rounded to 1e-3 px in the truth: a pixel on a disc's edge may flip.
            if diff > 2 * len(truth["clamps"]):
                fail(f"{ann_file}: image {img['id']}: RLE and full mask minus clamps differ in {diff} pixels")
            kp = ann["keypoints"]
            exp = truth["keypoints"]["center_px"] + truth["keypoints"]["tip_px"]
            if not np.allclose([kp[0], kp[1], kp[3], kp[4]], exp, atol=0.006) or kp[2] != 2 or kp[5] != 2:
                fail(f"{ann_file}: image {img['id']}: keypoints {kp} vs truth {exp}")
            if cats[[c["id"] for c in cats].index(ann["category_id"])]["name"] != truth["class"]:
                fail(f"{ann_file}: image {img['id']}: category differs from truth class {truth['class']}")
            total += 1
    print(f"check_coco: {total} images load in pycocotools and agree with masks and truth")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail("usage: check_coco.py DATASET_DIR")
    main(sys.argv[1])
