"""Operations on boxes and masks: IoU and box coding, suppression (NMS, Fast NMS, FF-NMS), mask assembly,
letterboxing, and the post-processing chain. Plain functions, with Module wrappers where useful."""
from .boxes import box_iou, crop_masks, decode_boxes, encode_boxes
from .masks import assemble_mask_logits, assemble_masks, paste_masks
from .nms import FastFeatureNMS, FastNMS, fast_feature_nms, fast_nms, nms, suppress

__all__ = ["box_iou", "crop_masks", "decode_boxes", "encode_boxes", "assemble_mask_logits", "assemble_masks",
           "paste_masks", "FastFeatureNMS", "FastNMS", "fast_feature_nms", "fast_nms", "nms", "suppress"]
