"""Bag analysis, re-estimation and linear stability analysis (``analyze``, ``reestimate``,
``stability``)."""
