"""vinelpr.datasets."""
