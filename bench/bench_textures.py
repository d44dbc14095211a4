"""How visible the blur is with photo and with procedural textures: prints figures, asserts nothing.

The same training samples (same seeds: same camera, motion and exposure; only the surfaces' textures
differ) are rendered with four texture configurations: procedural tiles only, the default
(procedural tiles and scikit-image's sample photos), and a photo bank folder (`make textures`) with
its procedural share and without procedural tiles. Per frame, on the noise-free render exposed to a
mean of 0.18 and sRGB-encoded: the gradient energy of the sharp first sub-frame G_sharp and of the
blurred exposure G_blur (mean squared Sobel gradient, (1/px)^2), the share of it the blur removes,
1 - G_blur / G_sharp, and the coherence of the sharp frame's gradients (structure tensor over
sigma = 2 px, energy-weighted: 1 where all gradients nearby point one way, as on stripes, along which
a blur leaves no trace; 0 isotropic). Frames whose median true blur is under 1 px are left out.

    PYTHONPATH=. nice -n 10 .venv/bin/python bench/bench_textures.py [--samples 40] [--texture-dir data/textures/photos]
"""

from __future__ import annotations

import argparse
import dataclasses

import cv2
import numpy as np

from blur_imu_ros.synth.render import SynthConfig, render_training_exposure
from blur_imu_ros.synth.shards import sample_seed
from blur_imu_ros.synth.textures import TextureConfig, linear_to_srgb

MIN_BLUR_PX = 1.0


def gradients(linear: np.ndarray, gain: float) -> tuple[np.ndarray, np.ndarray]:
    """Sobel gradients (1/px) of the sRGB-encoded grey image of gain * linear."""
    grey = linear_to_srgb(np.clip(linear * gain, 0, 1)).mean(axis=2)
    return cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3) / 8, cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3) / 8


def coherence(gx: np.ndarray, gy: np.ndarray, sigma: float = 2.0) -> float:
    """Energy-weighted structure-tensor coherence in [0, 1]."""
    jxx, jyy, jxy = (cv2.GaussianBlur(a, (0, 0), sigma) for a in (gx * gx, gy * gy, gx * gy))
    return float(np.sum(np.sqrt((jxx - jyy) ** 2 + 4 * jxy**2)) / max(float(np.sum(jxx + jyy)), 1e-12))


def measure(cfg: SynthConfig, seeds: list[int]) -> dict[str, float]:
    """Medians over the frames with visible blur: G_sharp, G_blur, the share removed by the blur, coherence."""
    sharp, blurred, removed, coherent = [], [], [], []
    for seed in seeds:
        sample, exp = render_training_exposure(seed, cfg)
        if np.nanmedian(np.hypot(*sample.flow_fw)) < MIN_BLUR_PX:
            continue
        gain = 0.18 / max(float(exp.first.mean()), 1e-6)
        gx, gy = gradients(exp.first, gain)
        bx, by = gradients(exp.linear, gain)
        gs, gb = float(np.mean(gx**2 + gy**2)), float(np.mean(bx**2 + by**2))
        coherent.append(coherence(gx, gy))
        sharp.append(gs)
        blurred.append(gb)
        removed.append(1 - gb / max(gs, 1e-12))
    return {"frames": len(sharp), "G_sharp": float(np.median(sharp)), "G_blur": float(np.median(blurred)),
            "removed": float(np.median(removed)), "coherence": float(np.median(coherent))}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=40)
    parser.add_argument("--texture-dir", default="data/textures/photos")
    parser.add_argument("--seed", type=int, default=4242)
    args = parser.parse_args()
    seeds = [sample_seed(args.seed, i) for i in range(args.samples)]
    base = SynthConfig()
    configs = {
        "procedural only": TextureConfig(skimage_photos=False),
        "default (procedural + scikit-image)": TextureConfig(),
        f"photo bank, train split, procedural share {TextureConfig().procedural_share}":
            TextureConfig(photo_dirs=(args.texture_dir,)),
        "photo bank, train split, photos only": TextureConfig(photo_dirs=(args.texture_dir,), procedural_share=0.0),
    }  # fmt: skip
    print(f"{args.samples} training samples {base.width}x{base.height}, frames with median blur >= {MIN_BLUR_PX} px")
    print("| textures | frames | G_sharp (1/px)^2 | G_blur (1/px)^2 | removed by blur | coherence |")
    print("|---|---|---|---|---|---|")
    for name, textures in configs.items():
        r = measure(dataclasses.replace(base, textures=textures), seeds)
        print(f"| {name} | {r['frames']} | {r['G_sharp']:.2e} | {r['G_blur']:.2e} | {r['removed']:.2f} "
              f"| {r['coherence']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
