"""vinelpr.losses."""
