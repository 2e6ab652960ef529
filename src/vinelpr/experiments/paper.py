"""The paper's published results on TEMPO-VINE and BLT, quoted for comparison.

Nothing here is computed: these are the numbers the MinkUNeXt-VINE++ paper reports
(see METHOD.md section 7), keyed by experiment, row and column, as
(Recall@1 %, Recall@1) in percent. Reports print them in a separate, labelled column.
"""

from __future__ import annotations

__all__ = ["PAPER_HEADS", "PAPER_RESULTS", "paper_value"]

#: experiment -> (row, column) -> (Recall@1 %, Recall@1)
PAPER_RESULTS: dict[str, dict[tuple[str, str], tuple[float | None, float | None]]] = {
    "final": {
        ("PointNetVLAD", "velodyne"): (30.55, 5.54),
        ("PointNetVLAD", "livox"): (25.15, 4.23),
        ("MinkLoc3Dv2", "velodyne"): (19.09, 2.53),
        ("MinkLoc3Dv2", "livox"): (18.64, 2.33),
        ("MinkUNeXt", "velodyne"): (20.77, 6.43),
        ("MinkUNeXt", "livox"): (16.62, 3.08),
        ("MinkUNeXt-VINE", "velodyne"): (94.57, 59.51),
        ("MinkUNeXt-VINE", "livox"): (73.58, 31.85),
        ("MinkUNeXt-VINE++ (fusion + re-ranking)", "fused"): (98.14, 89.32),
    },
    "fusion_ablation": {
        ("MinkUNeXt-VINE", "livox"): (62.79, 26.85),
        ("MinkUNeXt-VINE", "velodyne"): (88.38, 52.80),
        ("MinkUNeXt-VINE", "fused"): (96.28, 61.41),
    },
    "cross_sensor": {
        ("livox", "velodyne"): (60.00, 18.30),
        ("velodyne", "livox"): (64.29, 24.86),
        ("fused", "livox"): (66.69, 27.24),
        ("fused", "velodyne"): (85.85, 44.97),
        ("fused", "fused"): (96.28, 61.41),
    },
    "rerank_ablation": {
        ("flowering / livox", "none"): (62.79, 26.85),
        ("flowering / velodyne", "none"): (88.38, 52.80),
        ("flowering / fused", "none"): (96.28, 61.41),
        ("flowering / livox", "q, d"): (72.06, 53.23),
        ("flowering / velodyne", "q, d"): (94.70, 81.94),
        ("flowering / fused", "q, d"): (98.40, 89.90),
    },
    "blt_rerank": {
        ("MinkUNeXt-VINE", "none"): (76.82, 40.46),
        ("MinkUNeXt-VINE", "q, d"): (87.33, 86.02),
    },
    "cross_season_model_transfer": {
        ("flowering", "pre_harvest"): (None, 89.84),
        ("early_growth", "flowering"): (None, 40.98),
        ("early_growth", "pre_harvest"): (None, 49.98),
    },
}

#: re-ranking head inputs -> (parameters, FLOPs, MACs) as in the paper's table.
PAPER_HEADS: dict[str, tuple[int, int, int]] = {
    "q, d": (115_073, 114_752, 57_376),
    "q, d, q*d": (164_225, 163_904, 81_952),
    "q, d, q-d": (164_225, 163_904, 81_952),
    "q, d, q-d, q*d": (213_377, 213_056, 106_528),
}


def paper_value(experiment: str, row: str, column: str) -> tuple[float | None, float | None]:
    """(Recall@1 %, Recall@1) the paper reports for a cell, or (None, None)."""
    return PAPER_RESULTS.get(experiment, {}).get((row, column), (None, None))
