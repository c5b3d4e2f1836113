"""quadstation: gcs package."""
