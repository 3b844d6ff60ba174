"""Lightning loggers: the CSV metrics file and the optional Weights & Biases logger."""
