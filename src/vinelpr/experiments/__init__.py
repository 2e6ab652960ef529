"""vinelpr.experiments."""
