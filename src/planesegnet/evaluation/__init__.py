"""Evaluation as the field does it: COCO AP through pycocotools (``coco``), PlaneRCNN's VOI / RI / SC in two pixel
conventions (``segmentation``), the paper's dataset statistics (``statistics``), evaluators sharing
reset / process / evaluate (``evaluator``) and reports (``report``). See METRICS.md in this folder."""
from .coco import GroundTruth, ImageInfo, load_results, planes_to_results, results_to_planes, run_cocoeval
from .evaluator import (COCOEvaluator, DatasetEvaluator, DatasetEvaluators, EvalSample, EvaluationRun,
                        SegmentationEvaluator, SpeedEvaluator, run_evaluation)
from .segmentation import (CONVENTIONS, SegmentationScores, contingency_table, rand_index,
                           segmentation_covering, segmentation_scores, variation_of_information)
from .statistics import DatasetStatistics, compute_statistics, load_statistics

__all__ = [
    "GroundTruth", "ImageInfo", "load_results", "planes_to_results", "results_to_planes", "run_cocoeval",
    "COCOEvaluator", "DatasetEvaluator", "DatasetEvaluators", "EvalSample", "EvaluationRun",
    "SegmentationEvaluator", "SpeedEvaluator", "run_evaluation",
    "CONVENTIONS", "SegmentationScores", "contingency_table", "rand_index", "segmentation_covering",
    "segmentation_scores", "variation_of_information",
    "DatasetStatistics", "compute_statistics", "load_statistics",
]
