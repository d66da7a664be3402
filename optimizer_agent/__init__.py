"""optimizer_agent package."""
