"""phi: the encoder whose Euclidean distance should count transitions between states."""
