"""geoloc.paper: the paper's experiments.

- :mod:`geoloc.paper.demo`: the comparison of the paper on a synthetic scene (``geoloc demo``).
- :mod:`geoloc.paper.reproduce`: every scene and method of a real dataset with the paper's
  settings (``geoloc reproduce``), written beside :mod:`geoloc.paper.tables`, the paper's own
  numbers.
"""
