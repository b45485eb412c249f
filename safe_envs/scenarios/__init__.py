"""One module per thesis case study."""
