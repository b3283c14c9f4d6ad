"""From the analysis back to training, as the paper suggests: training starts focused on the
violation zones (``focus``), stability tracked during training (``tracking``), the training runs
that use both (``runs``), and ``improve`` rounds."""
