"""Camera tracking against the rendered map."""
