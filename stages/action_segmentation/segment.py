"""§6.1: from four saliency maps to one GrabCut mask per hand action."""
from __future__ import annotations

import numpy as np

REFERENCE_SIZE = 224  # the paper's 20×20 box filter is for images of this side


def foreground_mask(rgb: np.ndarray) -> np.ndarray:
    """(S, S) bool: the filled largest-area contour of the non-white pixels."""
    import cv2

    ink = (rgb.min(axis=2) < 250).astype(np.uint8)
    contours, _ = cv2.findContours(ink, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    mask = np.zeros(ink.shape, np.uint8)
    if contours:
        cv2.drawContours(mask, [max(contours, key=cv2.contourArea)], -1, 1, thickness=cv2.FILLED)
    return mask.astype(bool)


def action_maps(saliency: np.ndarray, fg: np.ndarray, blur: int) -> np.ndarray:
    """(4, S, S) maps in (-∞, 1]: saliency (4, s, s) resized to the image, each divided by its mean over
    the object, standardised per pixel across the four actions, times the foreground, box-blurred,
    then divided by its maximum over the foreground so that the thresholds 0.2 / 0.4 mean "a fifth /
    two fifths of the peak". The first division keeps what differs between the actions' maps — where
    they look — rather than how strong their gradients are overall: without it the action with the
    largest gradients won every pixel (its mask the whole object, the others' empty; measured on 200
    default-profile images: mean IoU 0.34 with 102 empty masks, 0.44 with none)."""
    import cv2

    size = fg.shape[0]
    sal = np.stack([cv2.resize(m.astype(np.float32), (size, size), interpolation=cv2.INTER_LINEAR) for m in saliency])
    if fg.any():
        sal = sal / np.maximum(sal[:, fg].mean(1), 1e-12)[:, None, None]
    z = (sal - sal.mean(0)) / (sal.std(0) + 1e-8)             # (4, S, S), per-pixel z-score over actions
    z *= fg
    k = max(1, round(blur * size / REFERENCE_SIZE))
    blurred = np.stack([cv2.blur(m, (k, k)) for m in z])      # normalised box filter
    peak = np.array([m[fg].max() if fg.any() else 0.0 for m in blurred])
    return np.where(peak[:, None, None] > 0, blurred / np.maximum(peak, 1e-12)[:, None, None], 0.0)


GRABCUT_SEED = 0


def grabcut(rgb: np.ndarray, fg: np.ndarray, score: np.ndarray, candidate: float, sure: float,
            iterations: int) -> np.ndarray:
    """(S, S) bool: GrabCut from sure (> sure), probable (> candidate) foreground, the rest of the
    object as probable background and everything off the object as sure background."""
    import cv2

    init = np.full(fg.shape, cv2.GC_BGD, np.uint8)
    init[fg] = cv2.GC_PR_BGD
    init[fg & (score > candidate)] = cv2.GC_PR_FGD
    init[fg & (score > sure)] = cv2.GC_FGD
    if not np.any(init == cv2.GC_FGD) and not np.any(init == cv2.GC_PR_FGD):
        return np.zeros(fg.shape, bool)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    # GrabCut's k-means draws from OpenCV's process-wide RNG: without a reset a mask depended on what
    # the worker segmented before it (measured: mean IoU 0.446 vs 0.449 on the same inputs)
    cv2.setRNGSeed(GRABCUT_SEED)
    cv2.grabCut(np.ascontiguousarray(rgb[..., ::-1]), init, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    return (init == cv2.GC_FGD) | (init == cv2.GC_PR_FGD)


def segment(rgb, saliency, p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masks (4, S, S) bool, the normalised maps (4, S, S) and the foreground (S, S) of one image.
    GrabCut runs on the image scaled to p.grabcut_size (if smaller); its masks are scaled back and
    kept on the object."""
    import cv2

    fg = foreground_mask(rgb)
    maps = action_maps(saliency, fg, p.blur)
    size, side = fg.shape[0], min(p.grabcut_size, fg.shape[0])
    small_rgb = _resized(rgb, side, cv2.INTER_AREA)
    small_fg = _resized(fg.astype(np.uint8), side, cv2.INTER_NEAREST) > 0
    masks = [grabcut(small_rgb, small_fg, _resized(m.astype(np.float32), side, cv2.INTER_AREA), p.candidate, p.sure,
                     p.grabcut_iterations) for m in maps]
    masks = np.stack([_resized(m.astype(np.uint8), size, cv2.INTER_NEAREST) > 0 for m in masks])
    return masks & fg, maps, fg


def _resized(image: np.ndarray, side: int, interpolation: int) -> np.ndarray:
    import cv2

    return cv2.resize(image, (side, side), interpolation=interpolation)


def map_auc(score: np.ndarray, truth: np.ndarray, fg: np.ndarray) -> float:
    """Probability that a true pixel of the object scores above a pixel of the rest of the object
    (ties count half): 0.5 when the map says nothing about where the parts are. NaN if either side
    is empty."""
    from scipy.stats import rankdata

    pos, neg = score[fg & truth], score[fg & ~truth]
    if not len(pos) or not len(neg):
        return float("nan")
    ranks = rankdata(np.concatenate([pos, neg]))
    return float((ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def iou(mask: np.ndarray, truth: np.ndarray) -> float:
    union = np.logical_or(mask, truth).sum()
    return float(np.logical_and(mask, truth).sum() / union) if union else float("nan")
