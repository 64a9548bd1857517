"""Learning the feedforward in torch: PGNN, standalone NN, benchmark NN, LS physical model."""
