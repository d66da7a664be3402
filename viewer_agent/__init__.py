"""viewer_agent package."""
