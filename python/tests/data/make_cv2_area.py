"""Writes cv2_area.npz: OpenCV's INTER_AREA resize (what the official ``resize_image`` calls)
of a small random image at the sizes test_image.py checks. Needs opencv-python:

    python python/tests/data/make_cv2_area.py
"""

import pathlib

import cv2
import numpy as np

SIZES = [27, 20, 33, 80, 110, (21, 47)]  # long sides, and one (h, w)

image = np.random.default_rng(1).integers(0, 256, (40, 55, 3), dtype=np.uint8)
out = {"image": image, "cv2": np.array(cv2.__version__)}
for i, size in enumerate(SIZES):
    if isinstance(size, int):
        s = size / max(image.shape[:2])
        h, w = int(round(image.shape[0] * s)), int(round(image.shape[1] * s))
    else:
        h, w = size
    out[f"resized{i}"] = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
np.savez_compressed(pathlib.Path(__file__).with_name("cv2_area.npz"), **out)
