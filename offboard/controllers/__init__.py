"""The thesis controllers: sliding surfaces, reaching laws, desired attitude, and the stacks by name."""
