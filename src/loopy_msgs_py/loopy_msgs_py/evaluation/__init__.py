"""Evaluation: trajectory (ATE, RPE), reconstruction (accuracy, completion, F1, depth L1), images (PSNR, SSIM)."""
