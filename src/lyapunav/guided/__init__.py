"""From the analysis back to training, as the paper suggests: training starts focused on the
violation zones, stability tracked during training, and ``improve`` rounds."""
