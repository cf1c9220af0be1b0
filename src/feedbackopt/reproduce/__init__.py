"""Reproductions of numerical studies from papers, one module per paper.

:mod:`feedbackopt.reproduce.haberle2021` regenerates section V of Häberle et al.
(2021) (Figs. 2 and 3 from their captions) and measures each of the paper's claims;
``feedbackopt reproduce haberle2021 --out DIR`` runs it from the command line.
"""

from .haberle2021 import run_study

__all__ = ["run_study"]
