"""vinelpr.sim."""
