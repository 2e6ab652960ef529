"""vinelpr.rerank."""
