"""tracker service package."""
