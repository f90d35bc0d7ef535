"""Reference PSNR / SSIM values for avdc's frame metrics (train/src/quality.rs), from scikit-image.

Run once; its output, reference.json, is committed beside it:

    python3 -m venv venv && venv/bin/pip install scikit-image==0.26.0 numpy==2.4.6
    venv/bin/python make_reference.py > reference.json

Images are 8-bit (stored as integers 0..255, read as k / 255 in float64, RGB, height x width x 3), so both sides
see exactly the same pixels. Metrics on [0, 1] RGB:
- PSNR  = 10 log10(1 / MSE)                          skimage.metrics.peak_signal_noise_ratio(data_range=1)
- SSIM  = Wang et al. 2004 with an 11x11 Gaussian window (sigma 1.5), K1 = 0.01, K2 = 0.03, population
          (not sample) covariances, mean over the pixels whose window lies inside the image, then the mean over
          channels: skimage.metrics.structural_similarity(gaussian_weights=True, sigma=1.5,
          use_sample_covariance=False, data_range=1, channel_axis=-1)
"""

import json
import math

import numpy as np
import skimage
from skimage.metrics import mean_squared_error, peak_signal_noise_ratio, structural_similarity


def pair(name, a, b):
    x, y = a.astype(np.float64) / 255.0, b.astype(np.float64) / 255.0
    mse = mean_squared_error(x, y)
    psnr = math.inf if mse == 0 else peak_signal_noise_ratio(x, y, data_range=1.0)
    ssim = structural_similarity(
        x, y, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0, channel_axis=-1
    )
    return {
        "name": name,
        "height": int(a.shape[0]),
        "width": int(a.shape[1]),
        "a": a.reshape(-1).tolist(),
        "b": b.reshape(-1).tolist(),
        "mse": float(mse),
        "psnr": "inf" if math.isinf(psnr) else float(psnr),
        "ssim": float(ssim),
    }


def main():
    rng = np.random.default_rng(20261220)
    u8 = lambda *s: rng.integers(0, 256, size=s, dtype=np.uint8)
    smooth = np.clip(
        (np.add.outer(np.arange(16), np.arange(16))[:, :, None] * np.array([8, 5, 3])) % 256, 0, 255
    ).astype(np.uint8)
    noisy = np.clip(smooth.astype(int) + rng.integers(-12, 13, size=smooth.shape), 0, 255).astype(np.uint8)
    wide = u8(20, 24, 3)
    cases = [
        pair("random 16x16", u8(16, 16, 3), u8(16, 16, 3)),
        pair("gradient vs gradient plus noise 16x16", smooth, noisy),
        pair("identical", smooth, smooth.copy()),
        pair("brightness shift +20", smooth, np.clip(smooth.astype(int) + 20, 0, 255).astype(np.uint8)),
        pair("constant grey vs constant lighter grey", np.full((12, 12, 3), 100, np.uint8), np.full((12, 12, 3), 110, np.uint8)),
        pair("non-square 20x24, one channel changed", wide, np.concatenate([wide[:, :, :2], u8(20, 24, 1)], axis=2)),
        pair("smallest: 11x11", u8(11, 11, 3), u8(11, 11, 3)),
    ]
    print(json.dumps({"generator": f"scikit-image {skimage.__version__}, numpy {np.__version__}", "cases": cases}))


if __name__ == "__main__":
    main()
