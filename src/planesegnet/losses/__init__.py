"""Anchor matching and the training losses (named dict; the trainer weights and sums them)."""
from .losses import (LOSS_NAMES, box_loss, compute_losses, confidence_loss, dice_loss, downsample_masks,
                     ignore_weighted_targets, loss_weights, mask_loss, semantic_loss, semantic_targets, weighted_sum)
from .matching import BACKGROUND, IGNORE, ignore_anchors, ignore_fraction, match_anchors, match_batch

__all__ = [
    "BACKGROUND", "IGNORE", "ignore_anchors", "ignore_fraction", "match_anchors", "match_batch",
    "LOSS_NAMES", "box_loss", "compute_losses", "confidence_loss", "dice_loss", "downsample_masks",
    "ignore_weighted_targets", "loss_weights", "mask_loss", "semantic_loss", "semantic_targets", "weighted_sum",
]
