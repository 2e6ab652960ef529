"""vinelpr.fusion."""
