"""vinelpr.retrieval."""
