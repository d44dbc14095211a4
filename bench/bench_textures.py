"""How visible the blur is with photo and with procedural textures: prints figures, asserts nothing.

The same training samples (same seeds: same camera, motion and exposure; only the surfaces' textures
differ) are rendered with four texture configurations: procedural tiles only, the default
(procedural tiles and scikit-image's sample photos), and a photo bank folder (`make textures`) with
its procedural share and without procedural tiles. Per frame, on the noise-free render exposed to a
mean of 0.18 and sRGB-encoded: the gradient energy of the sharp first sub-frame G_sharp and of the
blurred exposure G_blur (mean squared Sobel gradient, (1/px)^2), the share of it the blur removes,
1 - G_blur / G_sharp, and the coherence of the sharp frame's gradients (structure tensor over
sigma = 2 px, energy-weighted: 1 where all gradients nearby point one way, as on stripes, along which
a blur leaves no trace; 0 isotropic), all over the interiors of faces (away from depth edges, so
that the figures speak of texture, not silhouettes). Frames whose median true blur is under 1 px
are left out.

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


def face_interiors(depth: np.ndarray, margin: int = 2) -> np.ndarray:
    """Pixels inside smooth surfaces: relative depth change under 5 % per px, `margin` px from any edge."""
    gx = cv2.Sobel(depth, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(depth, cv2.CV_32F, 0, 1, ksize=3) / 8
    smooth = (np.hypot(gx, gy) < 0.05 * depth).astype(np.uint8)
    return cv2.erode(smooth, np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)).astype(bool)


def coherence(gx: np.ndarray, gy: np.ndarray, mask: np.ndarray, sigma: float = 2.0) -> float:
    """Energy-weighted structure-tensor coherence in [0, 1] over the mask."""
    jxx, jyy, jxy = (cv2.GaussianBlur(a, (0, 0), sigma)[mask] for a in (gx * gx, gy * gy, gx * gy))
    return float(np.sum(np.sqrt((jxx - jyy) ** 2 + 4 * jxy**2)) / max(float(np.sum(jxx + jyy)), 1e-12))


def measure(cfg: SynthConfig, seeds: list[int]) -> dict[str, np.ndarray]:
    """Per frame with visible blur, over the face interiors (texture, not silhouettes): G_sharp, G_blur,
    the share removed by the blur and the coherence."""
    rows = []
    for seed in seeds:
        sample, exp = render_training_exposure(seed, cfg)
        mask = face_interiors(exp.depth_first)
        if np.nanmedian(np.hypot(*sample.flow_fw)) < MIN_BLUR_PX or mask.mean() < 0.1:
            continue
        gain = 0.18 / max(float(exp.first.mean()), 1e-6)
        gx, gy = gradients(exp.first, gain)
        bx, by = gradients(exp.linear, gain)
        gs, gb = float(np.mean((gx**2 + gy**2)[mask])), float(np.mean((bx**2 + by**2)[mask]))
        rows.append((seed, gs, gb, 1 - gb / max(gs, 1e-12), coherence(gx, gy, mask)))
    return dict(zip(("seed", "G_sharp", "G_blur", "removed", "coherence"), np.array(rows).T, strict=True))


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
    print(
        f"{args.samples} training samples {base.width}x{base.height}; frames with median blur >= {MIN_BLUR_PX} px, "
        "figures over face interiors: medians over frames, and the per-frame ratio to procedural only"
    )
    print(
        "| textures | frames | G_sharp (1/px)^2 | G_sharp / procedural | G_blur (1/px)^2 | removed by blur "
        "| coherence |"
    )
    print("|---|---|---|---|---|---|---|")
    reference = None
    for name, textures in configs.items():
        r = measure(dataclasses.replace(base, textures=textures), seeds)
        reference = r if reference is None else reference  # the same frames: textures change no geometry
        ratio = np.median(r["G_sharp"] / reference["G_sharp"])
        print(
            f"| {name} | {len(r['seed'])} | {np.median(r['G_sharp']):.2e} | {ratio:.2f} | "
            f"{np.median(r['G_blur']):.2e} | {np.median(r['removed']):.2f} | {np.median(r['coherence']):.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
