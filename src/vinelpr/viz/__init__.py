"""vinelpr.viz."""
