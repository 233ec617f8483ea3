"""The paper reproduced: its cases, seed ensembles, claims, robustness, judge, figures, beyond."""
