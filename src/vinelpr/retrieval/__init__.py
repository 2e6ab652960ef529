"""vinelpr.retrieval: descriptor indexes, top-K search, Recall@N and evaluation.

Typical use::

    from vinelpr.datasets.splits import tempo_vine_test_pairs
    from vinelpr.retrieval import evaluate_protocol, recall_at_n, save_evaluation

    result = recall_at_n(db_desc, db_xy, q_desc, q_xy)          # one database/query set
    evaluation = evaluate_protocol(manifest, descriptors, tempo_vine_test_pairs(manifest))
    print(evaluation.table())
    save_evaluation(evaluation, "runs/x/eval")                  # JSON, CSV and plots
"""

from __future__ import annotations

from vinelpr.retrieval.errors import RetrievalError
from vinelpr.retrieval.evaluation import (
    DEFAULT_RERANK_K,
    check_not_trained_on,
    evaluate_pairs,
    evaluate_protocol,
    protocol_pairs,
)
from vinelpr.retrieval.index import (
    INDEX_KINDS,
    DescriptorIndex,
    FaissIndex,
    IndexConfig,
    NumpyIndex,
    SearchResult,
    TorchIndex,
    build_index,
    faiss_available,
)
from vinelpr.retrieval.metrics import (
    DEFAULT_MAX_N,
    TRUE_MATCH_RADIUS,
    RankingEvaluation,
    RecallResult,
    evaluate_ranking,
    has_true_match,
    one_percent_n,
    recall_at_n,
    required_k,
)
from vinelpr.retrieval.ranking import CandidateScorer, reorder_top_k, rerank_search, score_top_k
from vinelpr.retrieval.report import save_evaluation
from vinelpr.retrieval.results import (
    EVALUATION_FORMAT_VERSION,
    EvaluationResult,
    MeanRecall,
    PairEvaluation,
)
from vinelpr.retrieval.sets import (
    RUN_COLUMNS,
    DescriptorPair,
    DescriptorSet,
    ManifestLookup,
    manifest_rows,
    scan_keys,
)

__all__ = [
    "DEFAULT_MAX_N",
    "DEFAULT_RERANK_K",
    "EVALUATION_FORMAT_VERSION",
    "INDEX_KINDS",
    "RUN_COLUMNS",
    "TRUE_MATCH_RADIUS",
    "CandidateScorer",
    "DescriptorIndex",
    "DescriptorPair",
    "DescriptorSet",
    "EvaluationResult",
    "FaissIndex",
    "IndexConfig",
    "ManifestLookup",
    "MeanRecall",
    "NumpyIndex",
    "PairEvaluation",
    "RankingEvaluation",
    "RecallResult",
    "RetrievalError",
    "SearchResult",
    "TorchIndex",
    "build_index",
    "check_not_trained_on",
    "evaluate_pairs",
    "evaluate_protocol",
    "evaluate_ranking",
    "faiss_available",
    "has_true_match",
    "manifest_rows",
    "one_percent_n",
    "protocol_pairs",
    "recall_at_n",
    "reorder_top_k",
    "required_k",
    "rerank_search",
    "save_evaluation",
    "scan_keys",
    "score_top_k",
]
