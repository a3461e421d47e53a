"""Runtime signal generators: the base excitation and identification test forces."""
