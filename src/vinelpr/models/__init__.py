"""vinelpr.models."""
