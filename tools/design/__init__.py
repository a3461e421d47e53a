"""The offline design: platform, model, H-infinity synthesis, margins, checks."""
