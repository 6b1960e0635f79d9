"""phasing_env: the Piston-v0 Gymnasium environment."""
