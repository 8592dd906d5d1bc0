#!/usr/bin/env python3
"""Reads gen-occlusions pairs the way the reference PyTorch pix2pix's AlignedDataset does
(PIL, convert('RGB'), A = left half, B = right half, then to one grey channel for
--input_nc 1 --output_nc 1) and checks them against pairs.jsonl.

usage: check_pairs.py DATASET_DIR
"""
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image


def main(root):
    root = Path(root)
    n = 0
    for line in (root / "pairs.jsonl").read_text().splitlines():
        rec = json.loads(line)
        ab = Image.open(root / rec["file"]).convert("RGB")
        w, h = ab.size
        if w != 2 * h:
            sys.exit(f"check_pairs: {rec['file']}: {w}x{h} is not 2S x S")
        a = np.asarray(ab.crop((0, 0, w // 2, h)).convert("L"))
        b = np.asarray(ab.crop((w // 2, 0, w, h)).convert("L"))
        yy, xx = np.mgrid[0:h, 0:h]
        expect = b.copy()
        for cx, cy, r in rec["discs"]:
            expect[(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] = 255
        if not np.array_equal(a, expect):
            sys.exit(f"check_pairs: {rec['file']}: A is not B with the discs painted white")
        n += 1
    print(f"check_pairs: {n} pairs read as pix2pix's aligned dataset reads them")


if __name__ == "__main__":
    main(sys.argv[1])
