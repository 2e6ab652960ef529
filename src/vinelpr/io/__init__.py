"""vinelpr.io."""
