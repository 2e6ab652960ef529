"""vinelpr.rerank: the learned re-ranking head, candidate mining and its training.

Typical use::

    from vinelpr.datasets.splits import tempo_vine_test_pairs, tempo_vine_train
    from vinelpr.rerank import load_head, save_head, train_rerank_head
    from vinelpr.retrieval import evaluate_protocol

    train = tempo_vine_train(manifest)  # queries and database: the training runs
    head, report = train_rerank_head(manifest, descriptors, train, train)
    save_head("runs/x/rerank.pt", head)
    result = evaluate_protocol(manifest, descriptors, tempo_vine_test_pairs(manifest),
                               rerank_head=load_head("runs/x/rerank.pt"))

    # the default head of `vinelpr rerank train` (beyond the paper) also takes each
    # pair's Scan Context distance, from the scans' Scan Context matrices
    from vinelpr.rerank import DEFAULT_INPUTS
    from vinelpr.rerank.geometry import scan_context_matrices

    geometry = scan_context_matrices(manifest.column("path").tolist())
    head, report = train_rerank_head(manifest, descriptors, train, train,
                                     inputs=DEFAULT_INPUTS, geometry=geometry)
    result = evaluate_protocol(manifest, descriptors, tempo_vine_test_pairs(manifest),
                               geometry, rerank_head=head)
"""

from __future__ import annotations

from vinelpr.rerank.blend import blend_recall_at_1, blended_scores, choose_blend
from vinelpr.rerank.checkpoint import (
    HEAD_FORMAT,
    HEAD_FORMAT_VERSION,
    HeadFileError,
    load_head,
    save_head,
)
from vinelpr.rerank.head import (
    DEFAULT_HIDDEN,
    DEFAULT_INPUTS,
    INPUT_NAMES,
    PAPER_INPUTS,
    HeadComplexity,
    RerankHead,
    canonical_inputs,
)
from vinelpr.rerank.metrics import roc_auc
from vinelpr.rerank.mining import DEFAULT_K, POSITIVE_RADIUS, CandidatePairs, mine_candidates
from vinelpr.rerank.train import (
    RerankTrainConfig,
    RerankTrainReport,
    train_head,
    train_rerank_head,
)
from vinelpr.retrieval.ranking import reorder_top_k, rerank_search

__all__ = [
    "DEFAULT_HIDDEN",
    "DEFAULT_INPUTS",
    "DEFAULT_K",
    "HEAD_FORMAT",
    "HEAD_FORMAT_VERSION",
    "INPUT_NAMES",
    "PAPER_INPUTS",
    "POSITIVE_RADIUS",
    "CandidatePairs",
    "HeadComplexity",
    "HeadFileError",
    "RerankHead",
    "RerankTrainConfig",
    "RerankTrainReport",
    "blend_recall_at_1",
    "blended_scores",
    "canonical_inputs",
    "choose_blend",
    "load_head",
    "mine_candidates",
    "reorder_top_k",
    "rerank_search",
    "roc_auc",
    "save_head",
    "train_head",
    "train_rerank_head",
]
