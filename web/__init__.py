"""quadstation: web package."""
