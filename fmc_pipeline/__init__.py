"""fmc-pipeline: Facial Motion Cloning (Fratarcangeli, Schaerf, Forchheimer, Graphical Models 69, 2007)."""

__version__ = "0.1.0"
