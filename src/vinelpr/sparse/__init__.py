"""vinelpr.sparse."""
