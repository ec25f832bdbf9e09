"""fmc-pipeline: Facial Motion Cloning (Fratarcangeli, Schaerf, Forchheimer, 2007)."""

__version__ = "0.2.7"
