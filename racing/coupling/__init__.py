"""Coupling: the only code that sees both the sonar agent and the perception CNN."""
