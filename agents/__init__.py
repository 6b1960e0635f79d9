"""agents: controllers that close the co-phasing loop, their comparison and training."""
