"""vinelpr.localize."""
