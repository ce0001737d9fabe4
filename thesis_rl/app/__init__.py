"""The application, above the chapters' wings and the core (``tests/test_layers.py`` keeps the order).

- :mod:`thesis_rl.app.cli`: the ``thesis-rl`` command line;
- :mod:`thesis_rl.app.batch`: the notebook batch behind ``thesis-rl figures`` (every chapter executed
  at a profile, its figures checked against the registry, ``figures/INDEX.md``);
- :mod:`thesis_rl.app.report`: the README's results table (``thesis-rl readme``);
- :mod:`thesis_rl.app.book`: the HTML book built from the executed chapters (``thesis-rl book``);
- :mod:`thesis_rl.app.notebooks`: keeps each chapter's ``.py`` and ``.ipynb`` in step
  (``python -m thesis_rl.app.notebooks notebooks/NN_slug.py``).
"""
