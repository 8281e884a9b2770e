"""Training the correspondence network: rendered datasets, paired samples, the paper's losses, the loop."""
