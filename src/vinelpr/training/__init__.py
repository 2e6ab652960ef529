"""vinelpr.training."""
