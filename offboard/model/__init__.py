"""The thesis's quadrotor model: vehicle description, rotation and rate transforms, mixer, dynamics."""
