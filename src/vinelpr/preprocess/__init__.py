"""vinelpr.preprocess."""
