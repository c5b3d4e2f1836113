"""quadstation: offboard package."""
